//! The cell scenarios, written once and run on the user-space bus (daemon/joints/tests/cell.rs,
//! properties.rs, no_alloc.rs) and on vcan in the HIL guest (tests/hil/tests/joints.rs): a
//! master and simulated amplifiers, each on its own bus endpoint from `open`. The master runs
//! on a manual clock, so the tests run by cycles, not by wall time.
// Joint indices address several parallel arrays (config, states, references) at once.
#![allow(clippy::needless_range_loop)]

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use vservo_can::{CanError, CanFrame, CanTransport};
use vservo_canopen::sdo::{AbortCode, Address, SdoError};
use vservo_canopen::state::DriveState;
use vservo_joints::MAX_JOINTS;
use vservo_joints::clock::{Clock, ManualClock};
use vservo_joints::config::JointsConfig;
use vservo_joints::driver::{JointDriver, JointStates, SetPoint, StreamState, Submitted};
use vservo_joints::master::{BringUpError, EnableError, Fault, FaultReason, Master, MasterMode};
use vservo_math::robot::JointLag;
use vservo_sim::amplifier::Injection;
use vservo_sim::amplifier::cell::SimulatedJoints;

/// How long a test waits for a simulated drive's thread (only reached when broken).
const PATIENCE: Duration = Duration::from_secs(20);

pub fn config(name: &str, tpdo_window_ms: u64) -> JointsConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/cells")
        .join(name);
    let mut config = vservo_config::Cell::load(&path, &[]).unwrap().joints;
    // The TPDO window is wall time: generous so a loaded host (or a stalled TCG guest)
    // does not look like a missing TPDO. It is only waited for when a TPDO is missing.
    config.timeouts.tpdo_window_ms = tpdo_window_ms;
    // Likewise the SDO time-out (the transition time-out counts cycles of the clock).
    config.timeouts.sdo_ms = config.timeouts.sdo_ms.max(tpdo_window_ms);
    config
}

/// Initial joint positions: inside every joint's limits, different per joint.
pub fn initial_positions(config: &JointsConfig) -> Vec<f64> {
    config
        .joints
        .iter()
        .enumerate()
        .map(|(i, j)| j.lower + (j.upper - j.lower) * (0.3 + 0.07 * i as f64))
        .collect()
}

pub struct Cell<T: CanTransport> {
    pub clock: ManualClock,
    pub drives: SimulatedJoints,
    pub config: JointsConfig,
    pub initial: Vec<f64>,
    bus: std::marker::PhantomData<T>,
}

pub fn spawn_cell<T: CanTransport + Send + 'static>(
    config: JointsConfig,
    mut open: impl FnMut() -> T + 'static,
    inject: impl Fn(usize) -> Injection,
) -> (Cell<T>, T) {
    let clock = ManualClock::new(1_000_000_000);
    let initial = initial_positions(&config);
    // The master's endpoint first, so it sees every boot-up.
    let master_bus = open();
    let drives = SimulatedJoints::spawn(
        &config,
        &initial,
        JointLag::new(0.02).unwrap(),
        Arc::new(clock.clone()),
        || Ok::<_, CanError>(open()),
    )
    .unwrap();
    for (i, drive) in drives.amplifiers.iter().enumerate() {
        let injection = inject(i);
        drive.inject(|current| *current = injection);
    }
    let cell = Cell {
        clock,
        drives,
        config,
        initial,
        bus: std::marker::PhantomData,
    };
    (cell, master_bus)
}

pub fn bring_up<T: CanTransport + Send + 'static>(
    config: JointsConfig,
    open: impl FnMut() -> T + 'static,
) -> (Cell<T>, JointDriver<T>) {
    let (cell, bus) = spawn_cell(config, open, |_| Injection::default());
    let master = Master::bring_up(cell.config.clone(), bus, Box::new(cell.clock.clone())).unwrap();
    let mut driver = JointDriver::new(master);
    enable(&mut driver);
    (cell, driver)
}

/// Cycles until `mode` (`Standby`: with every drive Switched On), asserting no fault on the
/// way, at most `cycles`.
pub fn cycle_until<T: CanTransport>(driver: &mut JointDriver<T>, mode: MasterMode, cycles: u32) {
    let reached = |states: &JointStates| {
        states.mode == mode
            && (mode != MasterMode::Standby
                || states.drive_state[..states.joints]
                    .iter()
                    .all(|state| *state == DriveState::SwitchedOn))
    };
    for _ in 0..cycles {
        if reached(driver.states()) {
            return;
        }
        let states = driver.cycle().unwrap();
        assert_eq!(states.fault, None, "on the way to {mode:?}");
    }
    assert!(
        reached(driver.states()),
        "not {mode:?} after {cycles} cycles: {:?} {:?}",
        driver.states().mode,
        driver.states().drive_state
    );
}

/// The operator's enable, as `vservoctl enable` asks it: standby to operational.
pub fn enable<T: CanTransport>(driver: &mut JointDriver<T>) {
    driver.enable().unwrap();
    cycle_until(driver, MasterMode::Operational, 50);
}

/// Bring-up of every drive of `config_name`: Switched On, and nothing more until the
/// operator's enable (a second of cycles later still standing by); enabled, Operation
/// Enabled at the initial positions.
pub fn brings_up_every_drive<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + 'static,
) {
    let (cell, bus) = spawn_cell(config(config_name, window_ms), open, |_| {
        Injection::default()
    });
    let master = Master::bring_up(cell.config.clone(), bus, Box::new(cell.clock.clone())).unwrap();
    let mut driver = JointDriver::new(master);
    for _ in 0..cell.config.cycles_for_ms(1000) {
        let states = driver.cycle().unwrap();
        assert_eq!((states.mode, states.fault), (MasterMode::Standby, None));
    }
    for (joint, amp) in cell.drives.amplifiers.iter().enumerate() {
        assert_eq!(amp.status().state, DriveState::SwitchedOn, "joint {joint}");
    }
    enable(&mut driver);
    let states = *driver.cycle().unwrap();
    assert_eq!(states.joints, cell.config.joints.len());
    assert_eq!(states.mode, MasterMode::Operational);
    assert_eq!(states.fault, None);
    for joint in 0..states.joints {
        assert_eq!(states.drive_state[joint], DriveState::OperationEnabled);
        assert!((states.position[joint] - cell.initial[joint]).abs() < 1e-4);
        assert!((states.commanded[joint] - cell.initial[joint]).abs() < 1e-4);
        let amp = cell.drives.amplifiers[joint].status();
        assert_eq!(amp.state, DriveState::OperationEnabled);
    }
}

/// Closed loop like the visual loop: every `every` cycles a set point with the increment to
/// a smooth reference; the commanded positions track it and the actual ones settle on it.
pub fn follows_a_trajectory<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + 'static,
) {
    let (cell, mut driver) = bring_up(config(config_name, window_ms), open);
    let n = cell.config.joints.len();
    let dt = cell.config.cycle_s();
    let moves: Vec<f64> = (0..n)
        .map(|i| if i % 2 == 0 { 0.3 } else { -0.25 })
        .collect();
    let duration_cycles = 150u64;
    let reference = |k: u64, joint: usize| {
        let s = (k.min(duration_cycles) as f64 / duration_cycles as f64).clamp(0.0, 1.0);
        cell.initial[joint] + moves[joint] * (1.0 - (std::f64::consts::PI * s).cos()) / 2.0
    };
    let mut sequence = 0;
    let mut previous = [0.0; MAX_JOINTS];
    previous[..n].copy_from_slice(&cell.initial);
    for k in 1..=260u64 {
        if k % 3 == 1 && k < 200 {
            sequence += 1;
            let mut increments = [0.0; MAX_JOINTS];
            let states = driver.states();
            for (joint, increment) in increments.iter_mut().enumerate().take(n) {
                *increment =
                    reference(k + 2, joint) - (states.goal[joint] + states.remaining[joint]);
            }
            let capture_time_ns = driver.now_ns();
            // A visual loop at a third of the bus rate: each set point spread over 3 cycles.
            driver.submit(SetPoint {
                session: 0,
                session_start_ns: 0,
                sequence,
                capture_time_ns,
                span_ns: 3 * cell.config.cycle_ns(),
                increments,
            });
        }
        let states = *driver.cycle().unwrap();
        assert_eq!(states.fault, None, "cycle {k}");
        for joint in 0..n {
            let limit = &cell.config.joints[joint];
            let step = states.commanded[joint] - previous[joint];
            assert!(step.abs() <= limit.max_velocity * dt + 1e-9);
            assert!(
                (states.commanded[joint] - reference(k, joint)).abs() < 0.03,
                "cycle {k} joint {joint}: commanded {} reference {}",
                states.commanded[joint],
                reference(k, joint)
            );
            previous[joint] = states.commanded[joint];
        }
    }
    let states = *driver.states();
    for joint in 0..n {
        let goal = cell.initial[joint] + moves[joint];
        assert!(
            (states.commanded[joint] - goal).abs() < 1e-6,
            "joint {joint}"
        );
        assert!(
            (states.position[joint] - goal).abs() < 3e-5,
            "joint {joint}"
        );
        let amp = cell.drives.amplifiers[joint].status();
        assert_eq!(amp.target, cell.config.joints[joint].to_counts(goal));
    }
    // Manual clock: each set point is captured at one deadline and written at the next.
    assert_eq!(states.latency.count, sequence);
    assert_eq!(states.latency.max_ns, cell.config.cycle_ns());
    assert_eq!(
        states.stream,
        StreamState::Stopped,
        "no set point for 60 cycles"
    );
}

/// One cycle with a fresh set point towards `goal`, as a visual loop sends every frame.
pub fn track<T: CanTransport>(
    driver: &mut JointDriver<T>,
    goal: &[f64; MAX_JOINTS],
) -> vservo_joints::driver::JointStates {
    let states = *driver.states();
    let config = driver.master().config();
    let mut increments = [0.0; MAX_JOINTS];
    // The shortest whole number of cycles over which every increment is plausible.
    let mut cycles: f64 = 1.0;
    for joint in 0..states.joints {
        increments[joint] = goal[joint] - (states.goal[joint] + states.remaining[joint]);
        let per_cycle = config.joints[joint].max_velocity * config.cycle_s();
        cycles = cycles.max((increments[joint].abs() / per_cycle).ceil());
    }
    let capture_time_ns = driver.now_ns();
    driver.submit(SetPoint {
        session: 0,
        session_start_ns: 0,
        sequence: states.last_sequence.map_or(1, |s| s + 1),
        capture_time_ns,
        span_ns: cycles as u64 * config.cycle_ns(),
        increments,
    });
    *driver.cycle().unwrap()
}

/// A set point that moves `joint` by `fraction` of what its velocity limit allows over a
/// span of `cycles` bus cycles (plausible for `fraction` ≤ 1).
pub fn long_set_point<T: CanTransport>(
    driver: &JointDriver<T>,
    sequence: u64,
    joint: usize,
    fraction: f64,
    cycles: u64,
) -> SetPoint {
    let config = driver.master().config();
    let span_ns = cycles * config.cycle_ns();
    let mut increments = [0.0; MAX_JOINTS];
    increments[joint] = fraction * config.joints[joint].max_velocity * span_ns as f64 * 1e-9;
    SetPoint {
        session: 0,
        session_start_ns: 0,
        sequence,
        capture_time_ns: driver.now_ns(),
        span_ns,
        increments,
    }
}

/// Runs cycles until a fault or `max_cycles`; returns the fault.
fn run_until_fault<T: CanTransport>(driver: &mut JointDriver<T>, max_cycles: u64) -> Option<Fault> {
    for _ in 0..max_cycles {
        if let Some(fault) = driver.cycle().unwrap().fault {
            return Some(fault);
        }
    }
    None
}

/// Every fault injected while running is detected, on the right joint, with its reason,
/// within two cycles of becoming detectable; a reset brings the cell back.
pub fn detects_injected_faults_and_recovers<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + 'static,
) {
    let (cell, mut driver) = bring_up(config(config_name, window_ms), open);
    let n = cell.config.joints.len();
    let consumer_cycles = cell
        .config
        .cycles_for_ms(cell.config.heartbeat.master_consumer_ms.into());
    type Check = fn(&FaultReason) -> bool;
    type Case = (&'static str, fn(&mut Injection), Check, u64);
    let cases: [Case; 4] = [
        (
            "emergency",
            |i| i.emergency = Some(0x2310),
            |r| matches!(r, FaultReason::Emergency(e) if e.code == 0x2310),
            2,
        ),
        (
            "fault bit",
            |i| i.trip_fault = true,
            |r| matches!(r, FaultReason::DriveFault { statusword } if statusword & 0x08 != 0),
            2,
        ),
        (
            "missing TPDO",
            |i| i.tpdo_silent = true,
            |r| matches!(r, FaultReason::MissingTpdo),
            2,
        ),
        (
            "heartbeat stop",
            |i| i.heartbeat_stopped = true,
            |r| matches!(r, FaultReason::HeartbeatLost),
            0,
        ),
    ];
    // The warning bit is no fault: counted once per raising, the drive keeps running.
    cell.drives.amplifiers[0].inject(|i| i.warning = true);
    for _ in 0..5 {
        let states = driver.cycle().unwrap();
        assert_eq!(states.fault, None, "a warning is not a fault");
    }
    let states = *driver.states();
    assert_eq!(states.bus.warnings, 1, "{:?}", states.bus);
    assert_ne!(states.statusword[0] & 0x80, 0, "the warning bit is shown");
    assert_eq!(states.mode, MasterMode::Operational);
    cell.drives.amplifiers[0].inject(|i| *i = Injection::default());
    for (case, (name, inject, check, within)) in cases.into_iter().enumerate() {
        let joint = (case + 1) % n;
        for _ in 0..3 {
            assert_eq!(
                driver.cycle().unwrap().fault,
                None,
                "{name}: before injection"
            );
        }
        let injected_at = driver.states().cycle;
        cell.drives.amplifiers[joint].inject(inject);
        let within = if within == 0 {
            consumer_cycles + 2
        } else {
            within
        };
        let fault = run_until_fault(&mut driver, within)
            .unwrap_or_else(|| panic!("{name}: not detected within {within} cycles"));
        assert_eq!(fault.joint, joint, "{name}");
        assert!(check(&fault.reason), "{name}: {fault:?}");
        assert!(fault.cycle - injected_at <= within, "{name}: {fault:?}");
        assert_eq!(driver.states().mode, MasterMode::Fault);
        cell.drives.amplifiers[joint].inject(|i| *i = Injection::default());
        recover(&mut driver, &cell);
    }
}

/// Two drives silent for one cycle: two TPDOs missing, one cycle incomplete (what
/// `JointState::bus.missed_cycles` counts), no fault yet (`missing_tpdo_cycles` is 2).
pub fn late_answers_count_once_per_cycle<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + 'static,
) {
    let (cell, mut driver) = bring_up(config(config_name, window_ms), open);
    for _ in 0..3 {
        driver.cycle().unwrap();
    }
    let before = driver.states().bus;
    assert_eq!((before.missing_tpdos, before.incomplete_cycles), (0, 0));
    for joint in [1, 2] {
        cell.drives.amplifiers[joint].inject(|i| i.tpdo_silent = true);
    }
    let states = *driver.cycle().unwrap();
    assert_eq!(states.fault, None);
    assert_eq!(states.bus.missing_tpdos, 2);
    assert_eq!(states.bus.incomplete_cycles, 1);
    for joint in [1, 2] {
        cell.drives.amplifiers[joint].inject(|i| *i = Injection::default());
    }
    let states = *driver.cycle().unwrap();
    assert_eq!(states.fault, None);
    assert_eq!(states.bus.incomplete_cycles, 1);
}

/// The master's endpoint, made to stall on demand: with `stall` set, its next wait sleeps
/// through the whole time-out (the master's thread descheduled for the TPDO window) and then
/// returns what is queued.
struct StallingEndpoint<T> {
    inner: T,
    stall: Arc<AtomicBool>,
}

impl<T: CanTransport> CanTransport for StallingEndpoint<T> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        self.inner.send(frame)
    }

    fn receive(&mut self, timeout: Duration) -> Result<Option<CanFrame>, CanError> {
        if !timeout.is_zero() && self.stall.swap(false, Ordering::SeqCst) {
            std::thread::sleep(timeout + Duration::from_millis(5));
            return self.inner.receive(Duration::ZERO);
        }
        self.inner.receive(timeout)
    }
}

/// The master stalled through a whole TPDO window while every drive answered: the answers
/// queued in time count, the cycle is complete (the master's lateness is not the drives').
/// A drive that really is silent is still missing, once, when the master stalls.
pub fn answers_queued_while_the_master_stalled_count<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + 'static,
) {
    let (cell, bus) = spawn_cell(config(config_name, window_ms), open, |_| {
        Injection::default()
    });
    let stall = Arc::new(AtomicBool::new(false));
    let bus = StallingEndpoint {
        inner: bus,
        stall: stall.clone(),
    };
    let master = Master::bring_up(cell.config.clone(), bus, Box::new(cell.clock.clone())).unwrap();
    let mut driver = JointDriver::new(master);
    for _ in 0..3 {
        driver.cycle().unwrap();
    }
    let before = driver.states().bus;
    assert_eq!((before.missing_tpdos, before.incomplete_cycles), (0, 0));

    stall.store(true, Ordering::SeqCst);
    let states = *driver.cycle().unwrap();
    assert!(!stall.load(Ordering::SeqCst), "the master did not stall");
    assert_eq!(states.fault, None);
    assert_eq!(
        (states.bus.missing_tpdos, states.bus.incomplete_cycles),
        (0, 0),
        "answers queued during the stall were judged late: {:?}",
        states.bus
    );

    cell.drives.amplifiers[1].inject(|i| i.tpdo_silent = true);
    stall.store(true, Ordering::SeqCst);
    let states = *driver.cycle().unwrap();
    assert!(!stall.load(Ordering::SeqCst), "the master did not stall");
    assert_eq!(
        (states.bus.missing_tpdos, states.bus.incomplete_cycles),
        (1, 1),
        "{:?}",
        states.bus
    );
    assert_eq!(states.fault, None);
}

/// Fault reset (the drives back to standby, not enabled: the enable is refused until they
/// are Switched On, and they stay there until it comes) and the operator's enable, then a
/// small move to prove the drives follow again.
fn recover<T: CanTransport, C: CanTransport>(driver: &mut JointDriver<T>, cell: &Cell<C>) {
    assert!(
        driver.enable().is_err(),
        "enable refused with a latched fault"
    );
    assert!(driver.fault_reset().unwrap());
    cycle_until(driver, MasterMode::Standby, 50);
    for _ in 0..10 {
        assert_eq!(driver.cycle().unwrap().mode, MasterMode::Standby);
    }
    enable(driver);
    let n = cell.config.joints.len();
    let start = driver.states().commanded;
    let mut goal = start;
    goal[..n].iter_mut().for_each(|q| *q += 0.01);
    // 200 ms: the servo lag settles.
    let settle_cycles = (0.2 / cell.config.cycle_s()).ceil() as usize;
    for _ in 0..settle_cycles {
        let fault = track(driver, &goal).fault;
        assert_eq!(fault, None);
    }
    for joint in 0..n {
        let moved = driver.states().position[joint] - start[joint];
        assert!(
            (moved - 0.01).abs() < 1e-4,
            "joint {joint} moved {moved}: {:?} from {start:?}",
            driver.states()
        );
    }
}

/// A jammed joint: the following error is detected (by the master or the drive).
pub fn detects_a_following_error<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + 'static,
) {
    let (cell, mut driver) = bring_up(config(config_name, window_ms), open);
    let joint = 1;
    cell.drives.amplifiers[joint].inject(|i| i.stalled = true);
    let mut goal = driver.states().commanded;
    goal[joint] -= 0.6;
    let window = cell.config.joints[joint].following_error_rad;
    let timeout_cycles = cell
        .config
        .cycles_for_ms(cell.config.joints[joint].following_error_timeout_ms.into());
    let mut exceeded_at = None;
    let fault = loop {
        let states = track(&mut driver, &goal);
        if let Some(fault) = states.fault {
            break fault;
        }
        if exceeded_at.is_none()
            && (states.commanded[joint] - states.position[joint]).abs() > window
        {
            exceeded_at = Some(states.cycle);
        }
        assert!(states.cycle < 200, "no following error detected");
    };
    let exceeded_at = exceeded_at.expect("fault before the error exceeded the window");
    assert_eq!(fault.joint, joint);
    assert!(
        matches!(
            fault.reason,
            FaultReason::FollowingError { .. }
                | FaultReason::DriveFollowingError { .. }
                | FaultReason::Emergency(vservo_canopen::pdo::Emergency { code: 0x8611, .. })
        ),
        "{fault:?}"
    );
    assert!(
        fault.cycle <= exceeded_at + timeout_cycles + 2,
        "{fault:?} exceeded at {exceeded_at}"
    );
    cell.drives.amplifiers[joint].inject(|i| *i = Injection::default());
    recover(&mut driver, &cell);
}

/// Faults during bring-up: a refused transition and an SDO abort, each with its reason.
pub fn bring_up_reports_refusals<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + Clone + 'static,
) {
    let config = config(config_name, window_ms);
    let transition_cycles = config.cycles_for_ms(config.timeouts.transition_ms);
    let (cell, bus) = spawn_cell(config.clone(), open.clone(), |i| Injection {
        refuse_state: (i == 2).then_some(DriveState::OperationEnabled),
        ..Injection::default()
    });
    let mut master = Master::bring_up(config.clone(), bus, Box::new(cell.clock.clone()))
        .expect("Switched On is reached");
    match master.run_until_enabled() {
        Err(EnableError::FaultWhileEnabling(Fault {
            joint: 2,
            reason:
                FaultReason::TransitionTimeout {
                    state: DriveState::SwitchedOn,
                },
            cycle,
            ..
        })) => assert!(cycle <= transition_cycles + 3 + 2, "cycle {cycle}"),
        other => panic!("unexpected enable result: {other:?}"),
    }
    drop(cell);
    let address = Address::new(0x6060, 0);
    let (cell, bus) = spawn_cell(config.clone(), open, |i| Injection {
        sdo_abort: (i == 0).then_some((address, AbortCode::DEVICE_STATE)),
        ..Injection::default()
    });
    match Master::bring_up(config, bus, Box::new(cell.clock.clone())) {
        Err(BringUpError::Sdo {
            error:
                SdoError::Aborted {
                    address: a,
                    code: AbortCode::DEVICE_STATE,
                },
            node: 1,
            ..
        }) => assert_eq!(a, address),
        other => panic!("unexpected bring-up result: {other:?}"),
    }
}

/// The master falls silent (dropped mid-motion): every drive's heartbeat consumer
/// quick-stops it.
pub fn drives_stop_when_the_master_falls_silent<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + 'static,
) {
    let (cell, mut driver) = bring_up(config(config_name, window_ms), open);
    let mut increments = [0.0; MAX_JOINTS];
    increments.fill(0.2);
    let capture_time_ns = driver.now_ns();
    driver.submit(SetPoint {
        session: 0,
        session_start_ns: 0,
        sequence: 1,
        capture_time_ns,
        span_ns: 100 * cell.config.cycle_ns(),
        increments,
    });
    for _ in 0..10 {
        driver.cycle().unwrap();
    }
    drop(driver);
    let consumer_ms = u64::from(cell.config.heartbeat.drive_consumer_ms);
    let start = Instant::now();
    loop {
        // Time moves on without the master; the drives notice by their own clock.
        cell.clock.advance_ns(5_000_000);
        let stopped = cell.drives.amplifiers.iter().all(|a| {
            let s = a.status();
            s.master_lost && s.state != DriveState::OperationEnabled
        });
        if stopped {
            break;
        }
        assert!(
            start.elapsed() < PATIENCE,
            "drives kept running without the master"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    let silent_ns = cell.clock.now_ns();
    assert!(silent_ns > 0);
    for amp in &cell.drives.amplifiers {
        let status = amp.status();
        assert!(matches!(
            status.state,
            DriveState::QuickStopActive | DriveState::SwitchOnDisabled
        ));
        assert_eq!(status.target, status.actual, "holds where it stopped");
    }
    let _ = consumer_ms;
}

/// A stream of small increments, one per cycle (every third pair merged before its cycle)
/// and well within the limits, is applied in full: the command ends exactly at the start
/// plus their sum (the goal integrates them; the limiter only shapes the motion towards it).
pub fn a_stream_of_increments_is_applied_in_full<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + 'static,
) {
    let mut config = config(config_name, window_ms);
    config.stream.stale_cycles = 20;
    let (cell, mut driver) = bring_up(config, open);
    let n = cell.config.joints.len();
    let start = driver.states().commanded;
    let increment = |joint: usize| {
        if joint.is_multiple_of(2) {
            0.002
        } else {
            -0.0015
        }
    };
    let set_points = 80u64;
    let capture_time_ns = driver.now_ns();
    for sequence in 1..=set_points {
        let mut increments = [0.0; MAX_JOINTS];
        for joint in 0..n {
            increments[joint] = increment(joint);
        }
        let submitted = driver.submit(SetPoint {
            session: 0,
            session_start_ns: 0,
            sequence,
            capture_time_ns,
            span_ns: 0,
            increments,
        });
        // Every third set point comes with the next before a cycle (a burst): merged,
        // and its increments still count.
        if sequence % 3 == 1 {
            assert_eq!(submitted, Submitted::Pending);
            continue;
        }
        let merged = sequence % 3 == 2;
        assert_eq!(
            submitted,
            if merged {
                Submitted::Merged
            } else {
                Submitted::Pending
            }
        );
        driver.cycle().unwrap();
    }
    // The same sequence again is not followed.
    assert_eq!(
        driver.submit(SetPoint {
            session: 0,
            session_start_ns: 0,
            sequence: set_points,
            capture_time_ns,
            span_ns: 0,
            increments: [1.0; MAX_JOINTS],
        }),
        Submitted::Ignored
    );
    // Fewer cycles than the stale limit: the goal is still live while the command arrives.
    // The limiter brakes conservatively, so the command needs a few cycles to arrive;
    // all fewer than the stale limit, so the goal is still live.
    for _ in 1..cell.config.stream.stale_cycles {
        driver.cycle().unwrap();
    }
    let states = *driver.states();
    assert_eq!(states.stream, StreamState::Fresh);
    for joint in 0..n {
        let expected = start[joint] + set_points as f64 * increment(joint);
        assert!(
            (states.commanded[joint] - expected).abs() < 1e-9,
            "joint {joint}: commanded {} expected {expected}",
            states.commanded[joint]
        );
        assert_eq!(states.velocity[joint], 0.0, "arrived at rest");
    }
}

/// A hold drops what remains of the goal: with the goal far ahead, the stale stream ramps
/// the command to rest where it is, and it never moves towards the old goal again.
pub fn a_hold_drops_the_rest_of_the_goal<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + 'static,
) {
    let (cell, mut driver) = bring_up(config(config_name, window_ms), open);
    let start = driver.states().commanded[0];
    // Spread over far more cycles than the stale limit.
    let span_cycles = 20 * u64::from(cell.config.stream.stale_cycles);
    let set_point = long_set_point(&driver, 1, 0, 0.9, span_cycles);
    let whole_move = set_point.increments[0];
    assert_eq!(driver.submit(set_point), Submitted::Pending);
    let mut states = *driver.cycle().unwrap();
    while states.stream != StreamState::Holding {
        states = *driver.cycle().unwrap();
    }
    while states.velocity[0] != 0.0 {
        states = *driver.cycle().unwrap();
        assert_eq!(
            states.goal[0], states.commanded[0],
            "the goal follows the command"
        );
    }
    let rest = states.commanded[0];
    assert!(
        rest > start && rest < start + whole_move / 4.0,
        "stopped short: {rest}"
    );
    assert_eq!(
        states.remaining[0], 0.0,
        "the rest of the set point dropped"
    );
    for _ in 0..20 {
        states = *driver.cycle().unwrap();
        assert_eq!(
            states.commanded[0], rest,
            "no motion towards the dropped goal"
        );
    }
}

/// The set-point stream stops: hold after `stale_cycles`, controlled stop later, and old
/// data never moves the arm again until resumed.
pub fn stale_stream_holds_then_stops<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + 'static,
) {
    let (cell, mut driver) = bring_up(config(config_name, window_ms), open);
    let stale = u64::from(cell.config.stream.stale_cycles);
    let stop = stale + cell.config.cycles_for_ms(cell.config.stream.stop_after_ms);
    let far =
        |driver: &JointDriver<T>, sequence| long_set_point(driver, sequence, 0, 0.9, 10 * stop);
    driver.submit(far(&driver, 7));
    let dt = cell.config.cycle_s();
    let a = cell.config.joints[0].max_acceleration;
    let mut velocity = 0.0;
    for k in 1..=stop + 5 {
        let states = *driver.cycle().unwrap();
        let expected = if k <= stale {
            StreamState::Fresh
        } else if k <= stop {
            StreamState::Holding
        } else {
            StreamState::Stopped
        };
        assert_eq!(states.stream, expected, "cycle {k}");
        assert!((states.velocity[0] - velocity).abs() <= a * dt + 1e-9);
        if k > stale {
            assert!(
                states.velocity[0].abs() <= velocity.abs() + 1e-12,
                "slowing down"
            );
        }
        velocity = states.velocity[0];
    }
    assert_eq!(velocity, 0.0, "stopped");
    let held = driver.states().commanded[0];
    driver.submit(far(&driver, 8));
    for _ in 0..5 {
        driver.cycle().unwrap();
    }
    assert_eq!(driver.states().commanded[0], held, "ignored while stopped");
    driver.resume();
    driver.submit(far(&driver, 9));
    driver.cycle().unwrap();
    assert_eq!(driver.states().stream, StreamState::Fresh);
    assert!(
        driver.states().commanded[0] > held,
        "moves again after resume"
    );
}

/// Quick stop by request: controlword 0x02 to every drive, which leaves Operation Enabled
/// and holds; a reset re-enables from where the joints stopped.
pub fn quick_stop_by_controlword<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + 'static,
) {
    let (cell, mut driver) = bring_up(config(config_name, window_ms), open);
    let mut goal = driver.states().commanded;
    goal[0] += 0.3;
    for _ in 0..10 {
        track(&mut driver, &goal);
    }
    driver.quick_stop();
    for _ in 0..3 {
        let states = driver.cycle().unwrap();
        assert_eq!(states.mode, MasterMode::QuickStop);
        assert_eq!(states.fault, None);
    }
    for amp in &cell.drives.amplifiers {
        let status = amp.status();
        assert!(
            matches!(
                status.state,
                DriveState::QuickStopActive | DriveState::SwitchOnDisabled
            ),
            "{status:?}"
        );
        assert_eq!(status.target, status.actual);
    }
    driver.disable();
    cycle_until(&mut driver, MasterMode::Standby, 50);
    enable(&mut driver);
    let states = *driver.states();
    assert_eq!(states.mode, MasterMode::Operational);
    for joint in 0..states.joints {
        assert!((states.commanded[joint] - states.position[joint]).abs() < 1e-4);
    }
}

/// A set point is spread evenly over the bus cycles of its span: written from the next
/// cycle on, the goal advances by an equal share each cycle and ends at the whole increment,
/// whatever the ratio of the visual loop's period to the bus cycle.
pub fn a_set_point_is_spread_over_its_span<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + 'static,
) {
    let mut config = config(config_name, window_ms);
    config.stream.stale_cycles = 40;
    let (_cell, mut driver) = bring_up(config, open);
    let mut sequence = 0;
    for cycles in [1u64, 2, 5, 7] {
        sequence += 1;
        let set_point = long_set_point(&driver, sequence, 0, 0.5, cycles);
        let increment = set_point.increments[0];
        let start = driver.states().goal[0];
        assert_eq!(driver.submit(set_point), Submitted::Pending);
        for k in 1..=cycles {
            let states = *driver.cycle().unwrap();
            assert_eq!(
                states.last_sequence,
                Some(sequence),
                "written in the next cycle"
            );
            let expected = start + increment * k as f64 / cycles as f64;
            assert!(
                (states.goal[0] - expected).abs() < 1e-12,
                "span {cycles}, cycle {k}: goal {} expected {expected}",
                states.goal[0]
            );
        }
        // Nothing left to spread: the goal stays while the command arrives.
        let states = *driver.cycle().unwrap();
        assert!((states.goal[0] - (start + increment)).abs() < 1e-12);
        assert_eq!(states.remaining[0], 0.0);
        for _ in 0..20 {
            driver.cycle().unwrap();
        }
    }
    // A set point before the last one is spread carries the rest into its own span.
    let first = long_set_point(&driver, sequence + 1, 0, 0.5, 4);
    let second = long_set_point(&driver, sequence + 2, 0, 0.5, 4);
    let total = first.increments[0] + second.increments[0];
    let start = driver.states().goal[0];
    driver.submit(first);
    driver.cycle().unwrap();
    driver.cycle().unwrap();
    driver.submit(second);
    for _ in 0..4 {
        driver.cycle().unwrap();
    }
    let goal = driver.states().goal[0];
    assert!(
        (goal - (start + total)).abs() < 1e-12,
        "{goal} vs {}",
        start + total
    );
}

/// An implausible set point — an increment faster than the joint's velocity limit over its
/// span (1 rad, 1e12 rad) or non-finite — is refused: nothing of it reaches the goal, the
/// stream stops with the joint and value named, the joints ramp to rest within their
/// acceleration limits, and later set points of the same session are ignored until a new
/// operator session.
pub fn an_implausible_set_point_is_refused_and_the_arm_stops<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + 'static,
) {
    let (cell, mut driver) = bring_up(config(config_name, window_ms), open);
    let dt = cell.config.cycle_s();
    let frame_ns = 2 * cell.config.cycle_ns();
    let mut sequence = 0;
    let cases = [(1, 1.0), (0, 1e12), (2, f64::NAN), (1, -f64::INFINITY)];
    for (session, (joint, bad)) in (11..).zip(cases) {
        // Moving: a steady stream at half the velocity limit, a session of its own.
        let session_start_ns = driver.now_ns();
        let set_point = |driver: &JointDriver<T>, sequence, increment: f64| {
            let mut increments = [0.0; MAX_JOINTS];
            increments[joint] = increment;
            SetPoint {
                session,
                session_start_ns,
                sequence,
                capture_time_ns: driver.now_ns(),
                span_ns: frame_ns,
                increments,
            }
        };
        let steady = 0.5 * cell.config.joints[joint].max_velocity * frame_ns as f64 * 1e-9;
        for _ in 0..30 {
            sequence += 1;
            driver.submit(set_point(&driver, sequence, steady));
            driver.cycle().unwrap();
            driver.cycle().unwrap();
        }
        let before = *driver.states();
        assert_eq!(before.stream, StreamState::Fresh);
        assert!(before.velocity[joint] > 0.0, "moving");
        sequence += 1;
        assert_eq!(
            driver.submit(set_point(&driver, sequence, bad)),
            Submitted::Refused,
            "{bad}"
        );
        let refusal = driver.states().refusal;
        let mut states = *driver.cycle().unwrap();
        assert_eq!(states.stream, StreamState::Refused);
        let refusal = states.refusal.or(refusal).expect("the refusal is reported");
        assert_eq!((refusal.joint, refusal.sequence), (joint, sequence));
        assert!(refusal.increment.to_bits() == bad.to_bits(), "{refusal:?}");
        // Later set points of this session are ignored, even plausible ones.
        sequence += 1;
        assert_eq!(
            driver.submit(set_point(&driver, sequence, steady)),
            Submitted::Ignored
        );
        let a = cell.config.joints[joint].max_acceleration;
        let mut previous = before;
        let mut cycles = 0;
        while states.velocity[joint] != 0.0 {
            assert!(
                states.velocity[joint].abs() <= previous.velocity[joint].abs() + 1e-12,
                "slowing down"
            );
            assert!((states.velocity[joint] - previous.velocity[joint]).abs() <= a * dt + 1e-9);
            assert!(states.goal[joint].is_finite());
            previous = states;
            states = *driver.cycle().unwrap();
            cycles += 1;
            assert!(cycles < 1_000, "never stopped");
        }
        let rest = states.commanded[joint];
        let stop_distance =
            before.velocity[joint].powi(2) / (2.0 * a) + 2.0 * before.velocity[joint] * dt;
        assert!(
            rest - before.commanded[joint] <= stop_distance + 1e-9,
            "{bad}: stopped {} past the refusal, braking allows {stop_distance}",
            rest - before.commanded[joint]
        );
        for _ in 0..10 {
            assert_eq!(driver.cycle().unwrap().commanded[joint], rest, "held");
        }
        assert_eq!(driver.states().stream, StreamState::Refused);
    }
    // A new operator session resumes.
    let session_start_ns = driver.now_ns();
    let mut increments = [0.0; MAX_JOINTS];
    increments[0] = 0.001;
    let submitted = driver.submit(SetPoint {
        session: 99,
        session_start_ns,
        sequence: 1,
        capture_time_ns: driver.now_ns(),
        span_ns: frame_ns,
        increments,
    });
    assert_eq!(submitted, Submitted::Pending);
    let states = *driver.cycle().unwrap();
    assert_eq!(states.stream, StreamState::Fresh);
    assert_eq!(states.refusal, None);
}

/// Bring-up as CiA 301/402 and real drives want it: TPDO1's COB-ID keeps the drive's bit 30
/// (no RTR), every other PDO is disabled, 0x60C2 and 0x1006 carry the bus cycle, the
/// profile's init SDOs are written and read back; an optional object the drive lacks
/// (0x6066) is left out, a read-only object already holding the value (0x60C2:2) is
/// accepted; a read-only object holding another value, and a drive whose identity (0x1018)
/// is not the profile's, are refused with both values named, in one message without
/// repetition.
pub fn bring_up_configures_real_drives<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + Clone + 'static,
) {
    use vservo_config::drives::{DriveProfile, InitSdo};
    use vservo_sim::amplifier::{PRODUCT_CODE, VENDOR_ID};
    let mut config = config(config_name, window_ms);
    let profile = DriveProfile {
        vendor_id: Some(VENDOR_ID),
        product_code: Some(PRODUCT_CODE),
        init: vec![InitSdo {
            index: 0x6085,
            sub: 0,
            bits: 32,
            value: 2_500_000,
            name: "quick stop deceleration".into(),
        }],
        homing: None,
    };
    config.profiles.insert("sim".into(), profile.clone());
    for joint in &mut config.joints {
        joint.profile_name = Some("sim".into());
        joint.profile = profile.clone();
    }
    let absent = Address::new(0x6066, 0);
    let (cell, bus) = spawn_cell(config.clone(), open.clone(), |i| Injection {
        sdo_abort: (i == 1).then_some((absent, AbortCode::NO_OBJECT)),
        read_only: (i == 2).then_some(Address::new(0x60c2, 2)),
        ..Injection::default()
    });
    let master = Master::bring_up(config.clone(), bus, Box::new(cell.clock.clone()))
        .expect("a drive without 0x6066 and one with a read-only 0x60C2:2 are brought up");
    assert_eq!(master.mode(), MasterMode::Standby);
    for (joint, amp) in cell.drives.amplifiers.iter().enumerate() {
        let status = amp.status();
        let node = u32::from(config.joints[joint].node_id);
        assert_eq!(status.tpdo_cob, 0x4000_0180 + node, "bit 30 kept, valid");
        assert!(
            status.other_pdos_disabled,
            "joint {joint}: PDO 2-4 disabled"
        );
        assert_eq!(status.cycle_period_us, config.cycle_us());
        assert_eq!(u64::from(status.interpolation_ms), config.cycle_ms);
        assert_eq!(status.quick_stop_deceleration, 2_500_000, "init SDO");
    }
    drop(master);
    drop(cell);

    // A read-only interpolation period of 10 ms on a bus of another cycle.
    let mut other_cycle = config.clone();
    other_cycle.cycle_ms = 7;
    let (cell, bus) = spawn_cell(other_cycle.clone(), open.clone(), |i| Injection {
        read_only: (i == 0).then_some(Address::new(0x60c2, 1)),
        ..Injection::default()
    });
    let error = Master::bring_up(other_cycle, bus, Box::new(cell.clock.clone())).unwrap_err();
    assert!(
        matches!(
            error,
            BringUpError::ReadOnlyDiffers {
                wanted: 7,
                held: 10,
                ..
            }
        ),
        "{error}"
    );
    drop(cell);

    // The wrong drive on a node id.
    let mut wrong = config.clone();
    wrong.profiles.get_mut("sim").unwrap().product_code = Some(0x1234);
    wrong.joints[3].profile.product_code = Some(0x1234);
    let (cell, bus) = spawn_cell(wrong.clone(), open, |_| Injection::default());
    let error = Master::bring_up(wrong.clone(), bus, Box::new(cell.clock.clone())).unwrap_err();
    let text = error.to_string();
    assert!(
        matches!(error, BringUpError::WrongIdentity { node, .. } if node == wrong.joints[3].node_id),
        "{text}"
    );
    assert!(
        text.contains(&format!("{PRODUCT_CODE:#010x}")) && text.contains("0x00001234"),
        "both identities named: {text}"
    );
    assert!(
        std::error::Error::source(&error).is_none(),
        "the message is whole; a chain printer repeats nothing"
    );
    // An SDO error names the joint and the object once.
    let sdo = BringUpError::Sdo {
        joint: "a".into(),
        node: 1,
        error: SdoError::Timeout {
            address: Address::new(0x6066, 0),
        },
    };
    assert!(std::error::Error::source(&sdo).is_none());
    assert_eq!(sdo.to_string().matches("0x6066").count(), 1, "{sdo}");
}

/// No enable without the operator: a joint driver restarted while a drive is in Fault (its
/// master gone, a new one on the bus) brings the drives up to Switched On and leaves the
/// faulted one in Fault, latched and shown; `enable` is refused until `fault_reset`, which
/// returns the drives to standby only; the next `enable` powers them — and nothing moved.
pub fn a_restarted_driver_leaves_a_faulted_drive_disabled<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    mut open: impl FnMut() -> T + Clone + 'static,
) {
    let config = config(config_name, window_ms);
    let faulted = 1;
    let (cell, bus) = spawn_cell(config.clone(), open.clone(), |_| Injection::default());
    let master = Master::bring_up(config.clone(), bus, Box::new(cell.clock.clone())).unwrap();
    let mut driver = JointDriver::new(master);
    enable(&mut driver);
    cell.drives.amplifiers[faulted].inject(|i| i.trip_fault = true);
    for _ in 0..10 {
        if driver.cycle().unwrap().fault.is_some() {
            break;
        }
    }
    assert_eq!(driver.states().fault.map(|f| f.joint), Some(faulted));
    // The process dies; systemd starts a new one.
    drop(driver);
    let before: Vec<i32> = cell
        .drives
        .amplifiers
        .iter()
        .map(|a| a.status().actual)
        .collect();

    let master = Master::bring_up(config.clone(), open(), Box::new(cell.clock.clone()))
        .expect("a faulted drive does not fail the bring-up");
    assert_eq!(master.mode(), MasterMode::Fault);
    let mut driver = JointDriver::new(master);
    let fault = driver.states().fault.expect("the drive's fault is latched");
    assert_eq!(fault.joint, faulted);
    assert!(
        matches!(fault.reason, FaultReason::DriveFault { .. }),
        "{fault:?}"
    );
    for _ in 0..cell.config.cycles_for_ms(500) {
        assert_eq!(driver.cycle().unwrap().mode, MasterMode::Fault);
    }
    assert_eq!(
        cell.drives.amplifiers[faulted].status().state,
        DriveState::Fault,
        "no fault reset by the restarted driver"
    );
    for (joint, amp) in cell.drives.amplifiers.iter().enumerate() {
        assert_ne!(
            amp.status().state,
            DriveState::OperationEnabled,
            "joint {joint}"
        );
    }
    assert!(matches!(driver.enable(), Err(EnableError::Faulted(_))));

    assert!(driver.fault_reset().unwrap(), "the operator's fault reset");
    cycle_until(&mut driver, MasterMode::Standby, 50);
    for _ in 0..cell.config.cycles_for_ms(500) {
        assert_eq!(driver.cycle().unwrap().mode, MasterMode::Standby);
    }
    for (joint, amp) in cell.drives.amplifiers.iter().enumerate() {
        assert_eq!(amp.status().state, DriveState::SwitchedOn, "joint {joint}");
    }
    enable(&mut driver);
    for _ in 0..10 {
        let states = driver.cycle().unwrap();
        assert_eq!((states.mode, states.fault), (MasterMode::Operational, None));
    }
    for (joint, amp) in cell.drives.amplifiers.iter().enumerate() {
        let status = amp.status();
        assert_eq!(status.state, DriveState::OperationEnabled, "joint {joint}");
        assert!(
            (status.actual - before[joint]).abs() <= 1,
            "joint {joint} moved from {} to {}",
            before[joint],
            status.actual
        );
    }
}

/// The operator's disable: a controlled stop, then every drive back to Switched On; set
/// points of the session that ran before are not followed after the next enable.
pub fn disable_stops_and_returns_to_standby<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + 'static,
) {
    let (cell, mut driver) = bring_up(config(config_name, window_ms), open);
    let before = driver.master().now_ns();
    cell.clock.advance_ns(1_000_000);
    let session_start_ns = driver.master().now_ns();
    assert!(session_start_ns > before);
    let set_point = |driver: &mut JointDriver<T>, sequence: u64| {
        let mut increments = [0.0; MAX_JOINTS];
        increments[0] = 0.2 * driver.master().config().cycle_s();
        driver.submit(SetPoint {
            sequence,
            session: 7,
            session_start_ns,
            capture_time_ns: driver.now_ns(),
            span_ns: 0,
            increments,
        })
    };
    for sequence in 1..=20 {
        set_point(&mut driver, sequence);
        driver.cycle().unwrap();
    }
    assert!(driver.states().velocity[0] > 0.0, "moving");
    driver.disable();
    cycle_until(&mut driver, MasterMode::Standby, 200);
    for (joint, amp) in cell.drives.amplifiers.iter().enumerate() {
        assert_eq!(amp.status().state, DriveState::SwitchedOn, "joint {joint}");
    }
    let held = driver.states().position[0];
    enable(&mut driver);
    for sequence in 21..=40 {
        assert_eq!(set_point(&mut driver, sequence), Submitted::Ignored);
        driver.cycle().unwrap();
    }
    assert!(
        (driver.states().position[0] - held).abs() < 1e-6,
        "the old session moved it"
    );
}

/// Error frames from the CAN controller (as SocketCAN reports them, sent here by another
/// bus member): warning and passive are counted and shown, not faults; bus-off faults at
/// once, as every joint's; after the controller's restart a fault reset and an enable bring
/// the drives back.
pub fn bus_errors_are_seen_and_bus_off_faults<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    mut open: impl FnMut() -> T + Clone + 'static,
) {
    use vservo_can::{BusError, ErrorClass, ErrorState};
    let (cell, mut driver) = bring_up(config(config_name, window_ms), open.clone());
    let mut controller = open();
    let controller_problem = |problem: u8| {
        CanFrame::Error(BusError::new(
            &[ErrorClass::Controller],
            [0, problem, 0, 0, 0, 0, 0, 0],
        ))
    };
    for (frame, state) in [
        (controller_problem(0x08), ErrorState::Warning),
        (controller_problem(0x20), ErrorState::Passive),
        (controller_problem(0x40), ErrorState::Active),
    ] {
        controller.send(&frame).unwrap();
        let states = driver.cycle().unwrap();
        assert_eq!(states.bus.error_state, state);
        assert_eq!((states.mode, states.fault), (MasterMode::Operational, None));
    }
    controller
        .send(&CanFrame::Error(BusError::new(
            &[ErrorClass::BusOff],
            [0; 8],
        )))
        .unwrap();
    let states = *driver.cycle().unwrap();
    assert_eq!(states.bus.error_state, ErrorState::BusOff);
    assert_eq!(states.bus.error_frames, 4);
    let fault = states.fault.expect("bus-off faults");
    assert_eq!((fault.reason, fault.node), (FaultReason::BusOff, 0));
    assert_eq!(states.mode, MasterMode::Fault);
    // Restarted (the kernel's restart-ms, or `ip link set ... type can restart`).
    controller
        .send(&CanFrame::Error(BusError::new(
            &[ErrorClass::Restarted],
            [0; 8],
        )))
        .unwrap();
    driver.cycle().unwrap();
    assert_eq!(driver.states().bus.error_state, ErrorState::Active);
    recover(&mut driver, &cell);
}

/// A transport whose sends fail while `failing` is set, as a full transmit queue does.
pub struct FailingSends<T> {
    pub inner: T,
    pub failing: Arc<AtomicBool>,
}

impl<T: CanTransport> CanTransport for FailingSends<T> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        if self.failing.load(Ordering::SeqCst) {
            return Err(CanError::Send(std::io::Error::from_raw_os_error(
                libc::ENOBUFS,
            )));
        }
        self.inner.send(frame)
    }

    fn receive(&mut self, timeout: Duration) -> Result<Option<CanFrame>, CanError> {
        self.inner.receive(timeout)
    }
}

/// A full transmit queue: the cycle's frames are dropped and counted, the cycle goes on;
/// `timeouts.send_failure_cycles` such cycles in a row fault.
pub fn a_full_transmit_queue_drops_frames_then_faults<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + 'static,
) {
    let config = config(config_name, window_ms);
    let limit = config.timeouts.send_failure_cycles;
    let (cell, bus) = spawn_cell(config, open, |_| Injection::default());
    let failing = Arc::new(AtomicBool::new(false));
    let bus = FailingSends {
        inner: bus,
        failing: failing.clone(),
    };
    let master = Master::bring_up(cell.config.clone(), bus, Box::new(cell.clock.clone())).unwrap();
    let mut driver = JointDriver::new(master);
    enable(&mut driver);
    let per_cycle = cell.config.joints.len() as u64 + 1;
    failing.store(true, Ordering::SeqCst);
    for cycle in 1..limit {
        let states = driver.cycle().unwrap();
        assert_eq!(states.fault, None, "cycle {cycle} of {limit}");
        assert!(states.bus.dropped_frames >= u64::from(cycle) * per_cycle);
    }
    failing.store(false, Ordering::SeqCst);
    let states = driver.cycle().unwrap();
    assert_eq!(states.fault, None, "a sent cycle starts the count afresh");
    failing.store(true, Ordering::SeqCst);
    let mut cycles = 0;
    let fault = loop {
        cycles += 1;
        if let Some(fault) = driver.cycle().unwrap().fault {
            break fault;
        }
        assert!(cycles <= limit, "no fault after {cycles} failing cycles");
    };
    assert_eq!(cycles, limit);
    assert_eq!(fault.reason, FaultReason::SendFailed);
    failing.store(false, Ordering::SeqCst);
    recover(&mut driver, &cell);
}

/// Another master on the bus (a second bus member sending what only a master sends: SYNC, an
/// RPDO to one of our drives, an NMT command, a heartbeat as our node id): each faults at
/// once, named by its COB-ID; with it gone, a fault reset and an enable bring the drives back.
pub fn a_foreign_master_faults<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    mut open: impl FnMut() -> T + Clone + 'static,
) {
    use vservo_canopen::nmt::NmtCommand;
    use vservo_canopen::pdo::{self, Rpdo1};
    let (cell, mut driver) = bring_up(config(config_name, window_ms), open.clone());
    let mut other = open();
    let node = cell.config.joints[1].node_id;
    let master_id = cell.config.heartbeat.master_node_id;
    let frames = [
        (pdo::sync_frame(), 0x080),
        (
            Rpdo1 {
                controlword: 0x0f,
                target: 0,
            }
            .frame(node),
            0x200 + u16::from(node),
        ),
        (NmtCommand::Start.frame(node), 0x000),
        (
            vservo_canopen::nmt::heartbeat_frame(
                master_id,
                vservo_canopen::nmt::NmtState::Operational,
            ),
            0x700 + u16::from(master_id),
        ),
    ];
    for (frame, cob_id) in frames {
        other.send(&frame).unwrap();
        let states = *driver.cycle().unwrap();
        let fault = states.fault.expect("another master faults");
        assert_eq!(
            fault.reason,
            FaultReason::ForeignMaster { cob_id },
            "{frame:?}"
        );
        assert_eq!(states.mode, MasterMode::Fault);
        recover(&mut driver, &cell);
    }
}

/// Homing (CiA 402 mode 6): joints whose profile homes are not referenced after bring-up,
/// and the enable is refused until the operator's homing; it runs the profile's method (the
/// simulated drive's "on the current position": the position becomes the home offset, the
/// joint does not move), returns those drives to CSP and Switched On, leaves the others
/// Switched On; then the enable and a move work. A method the drive does not run faults
/// with its homing error.
pub fn homing_references_the_joints_before_they_may_servo<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + Clone + 'static,
) {
    use vservo_config::drives::{DriveProfile, Homing};
    let homing_config = |method: i8| {
        let mut config = config(config_name, window_ms);
        let joint = &config.joints[1];
        let home = 0.5 * (joint.lower + joint.upper) + 0.1;
        let offset = joint.to_counts(home);
        let profile = DriveProfile {
            homing: Some(Homing {
                method,
                speed_switch: 1000,
                speed_zero: 100,
                acceleration: 0,
                offset,
                timeout_ms: 200,
            }),
            ..DriveProfile::default()
        };
        config.profiles.insert("homed".into(), profile.clone());
        config.joints[1].profile_name = Some("homed".into());
        config.joints[1].profile = profile;
        (config, home, offset)
    };
    let (config, home, offset) = homing_config(37);
    let (cell, bus) = spawn_cell(config.clone(), open.clone(), |_| Injection::default());
    let master = Master::bring_up(config.clone(), bus, Box::new(cell.clock.clone())).unwrap();
    let mut driver = JointDriver::new(master);
    driver.cycle().unwrap();
    assert!(!driver.states().referenced);
    assert!(matches!(
        driver.enable(),
        Err(EnableError::NotReferenced { joint: 1, .. })
    ));
    let before: Vec<i32> = cell
        .drives
        .amplifiers
        .iter()
        .map(|a| a.status().actual)
        .collect();
    driver.home().unwrap();
    let mut cycles = 0;
    while driver.cycle().unwrap().mode == MasterMode::Homing {
        cycles += 1;
        assert!(cycles < 100, "homing never ended: {:?}", driver.states());
    }
    let states = *driver.states();
    assert_eq!((states.mode, states.fault), (MasterMode::Standby, None));
    assert!(states.referenced);
    for (joint, amp) in cell.drives.amplifiers.iter().enumerate() {
        let status = amp.status();
        assert_eq!(status.state, DriveState::SwitchedOn, "joint {joint}");
        let expected = if joint == 1 { offset } else { before[joint] };
        assert_eq!(status.actual, expected, "joint {joint}");
    }
    let homed_at = cell.config.joints[1].to_rad(offset);
    assert!((states.position[1] - homed_at).abs() < 1e-9);
    assert!((homed_at - home).abs() < 1e-4, "within a count of the home");
    enable(&mut driver);
    let mut goal = driver.states().commanded;
    goal[1] += 0.01;
    for _ in 0..(0.3 / cell.config.cycle_s()) as usize {
        assert_eq!(track(&mut driver, &goal).fault, None);
    }
    assert!(
        (driver.states().position[1] - (home + 0.01)).abs() < 1e-4,
        "back in CSP: {:?}",
        driver.states().position
    );
    drop(driver);
    drop(cell);

    let (config, _, _) = homing_config(1);
    let (cell, bus) = spawn_cell(config.clone(), open, |_| Injection::default());
    let master = Master::bring_up(config, bus, Box::new(cell.clock.clone())).unwrap();
    let mut driver = JointDriver::new(master);
    driver.cycle().unwrap();
    driver.home().unwrap();
    let fault = loop {
        if let Some(fault) = driver.cycle().unwrap().fault {
            break fault;
        }
        assert!(driver.states().cycle < 200, "no homing error");
    };
    assert_eq!(fault.joint, 1);
    assert!(
        matches!(fault.reason, FaultReason::HomingError { .. }),
        "{fault:?}"
    );
    assert!(!driver.states().referenced);
}

/// A drive that reset itself (a power loss: boot-up, pre-operational, unconfigured) latches a
/// fault; the operator's fault reset configures it again as bring-up did, and the enable
/// brings every drive back, the rebooted one following set points again.
pub fn a_rebooted_drive_is_configured_again_by_the_fault_reset<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + 'static,
) {
    let (cell, mut driver) = bring_up(config(config_name, window_ms), open);
    let rebooted = 1;
    cell.drives.amplifiers[rebooted].inject(|i| i.reboot = true);
    let fault = loop {
        if let Some(fault) = driver.cycle().unwrap().fault {
            break fault;
        }
        assert!(driver.states().cycle < 500, "the reboot went unseen");
    };
    assert_eq!(fault.joint, rebooted, "{fault:?}");
    recover(&mut driver, &cell);
}
