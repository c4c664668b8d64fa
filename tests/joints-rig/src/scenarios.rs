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
use vservo_joints::driver::{JointDriver, SetPoint, StreamState, Submitted};
use vservo_joints::master::{BringUpError, Fault, FaultReason, Master, MasterMode};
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
    (cell, JointDriver::new(master))
}

/// Bring-up of every drive of `config_name`: Operation Enabled at the initial positions.
pub fn brings_up_every_drive<T: CanTransport + Send + 'static>(
    config_name: &str,
    window_ms: u64,
    open: impl FnMut() -> T + 'static,
) {
    let (cell, mut driver) = bring_up(config(config_name, window_ms), open);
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
            for (joint, increment) in increments.iter_mut().enumerate().take(n) {
                *increment = reference(k + 2, joint) - driver.states().goal[joint];
            }
            let capture_time_ns = driver.now_ns();
            driver.submit(SetPoint {
                session: 0,
                session_start_ns: 0,
                sequence,
                capture_time_ns,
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
    let mut increments = [0.0; MAX_JOINTS];
    for joint in 0..states.joints {
        increments[joint] = goal[joint] - states.goal[joint];
    }
    let capture_time_ns = driver.now_ns();
    driver.submit(SetPoint {
        session: 0,
        session_start_ns: 0,
        sequence: states.last_sequence.map_or(1, |s| s + 1),
        capture_time_ns,
        increments,
    });
    *driver.cycle().unwrap()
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
    let cases: [Case; 5] = [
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
            "warning bit",
            |i| i.warning = true,
            |r| matches!(r, FaultReason::DriveWarning { .. }),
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

/// Fault reset and re-enable, then a small move to prove the drives follow again.
fn recover<T: CanTransport>(driver: &mut JointDriver<T>, cell: &Cell<T>) {
    driver.reset_faults();
    let mut cycles = 0;
    while driver.states().mode != MasterMode::Operational {
        let states = driver.cycle().unwrap();
        assert_eq!(states.fault, None, "re-enabling");
        cycles += 1;
        assert!(
            cycles < 50,
            "not re-enabled: {:?}",
            driver.states().drive_state
        );
    }
    let n = cell.config.joints.len();
    let start = driver.states().commanded;
    let mut goal = start;
    goal[..n].iter_mut().for_each(|q| *q += 0.01);
    for _ in 0..20 {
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
    let result = Master::bring_up(config.clone(), bus, Box::new(cell.clock.clone()));
    match result {
        Err(BringUpError::Fault(Fault {
            joint: 2,
            reason:
                FaultReason::TransitionTimeout {
                    state: DriveState::SwitchedOn,
                },
            cycle,
            ..
        })) => assert!(cycle <= transition_cycles + 3 + 2, "cycle {cycle}"),
        other => panic!("unexpected bring-up result: {other:?}"),
    }
    drop(cell);
    let address = Address::new(0x6060, 0);
    let (cell, bus) = spawn_cell(config.clone(), open, |i| Injection {
        sdo_abort: (i == 0).then_some((address, AbortCode::DEVICE_STATE)),
        ..Injection::default()
    });
    match Master::bring_up(config, bus, Box::new(cell.clock.clone())) {
        Err(BringUpError::Sdo {
            source:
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
    let (_cell, mut driver) = bring_up(config(config_name, window_ms), open);
    let start = driver.states().commanded[0];
    let mut increments = [0.0; MAX_JOINTS];
    increments[0] = 2.0; // far more than the stale limit's cycles can cover
    let capture_time_ns = driver.now_ns();
    driver.submit(SetPoint {
        session: 0,
        session_start_ns: 0,
        sequence: 1,
        capture_time_ns,
        increments,
    });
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
    assert!(rest > start && rest < start + 1.0, "stopped short: {rest}");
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
    let mut increments = [0.0; MAX_JOINTS];
    increments[0] = 1.0;
    let capture_time_ns = driver.now_ns();
    driver.submit(SetPoint {
        session: 0,
        session_start_ns: 0,
        sequence: 7,
        capture_time_ns,
        increments,
    });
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
    driver.submit(SetPoint {
        session: 0,
        session_start_ns: 0,
        sequence: 8,
        capture_time_ns,
        increments,
    });
    for _ in 0..5 {
        driver.cycle().unwrap();
    }
    assert_eq!(driver.states().commanded[0], held, "ignored while stopped");
    driver.resume();
    driver.submit(SetPoint {
        session: 0,
        session_start_ns: 0,
        sequence: 9,
        capture_time_ns,
        increments,
    });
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
    driver.reset_faults();
    for _ in 0..10 {
        driver.cycle().unwrap();
    }
    let states = *driver.states();
    assert_eq!(states.mode, MasterMode::Operational);
    for joint in 0..states.joints {
        assert!((states.commanded[joint] - states.position[joint]).abs() < 1e-4);
    }
}
