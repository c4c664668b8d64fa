//! The constant-period bus cycle, in one process and in real time: `run_driver` on a thread
//! with simulated amplifiers on the in-process user-space bus, this test publishing set points
//! over iceoryx2 (a namespace of its own) and watching the SYNC frames on the bus. The visual
//! loop runs at 100 Hz, then 30 Hz, then 200 Hz, then 100 Hz with frames missing, then stops:
//! the SYNCs keep the bus period throughout (the cycles' nominal times exactly, the SYNCs a
//! bus member receives by their median), each set point reaches the bus at the first cycle
//! after it arrives, every increment counts, and the stale stream holds, then stops.
//! Wall-time figures are printed and only checked against generous bounds.

#![allow(clippy::needless_range_loop)] // joint indices address parallel arrays

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use vservo_can::{CanId, CanTransport, UserBus};
use vservo_joints::MAX_JOINTS;
use vservo_joints::clock::{Clock, MonotonicClock};
use vservo_joints::config::JointsConfig;
use vservo_joints::driver::JointDriver;
use vservo_joints::master::Master;
use vservo_joints::process::run_driver;
use vservo_joints_rig::Controller;
use vservo_math::robot::JointLag;
use vservo_messages::{
    DrivesMode, JointStreamState, JointsCommand, JointsRequest, Services, Shutdown,
    monotonic_now_ns, open_node,
};
use vservo_sim::amplifier::cell::SimulatedJoints;
use vservo_test_support::unique_name;

const INCREMENT_RAD: f64 = 0.002;
/// Only reached when the exchange is broken.
const PATIENCE: Duration = Duration::from_secs(30);

/// The visual loop's phases: its period (ms) and set points; `None`: frames missing.
const PHASES: [(f64, Option<u64>); 5] = [
    (10.0, Some(40)),
    (100.0 / 3.0, Some(12)),
    (5.0, Some(40)),
    (10.0, None),
    (10.0, Some(20)),
];

fn config() -> JointsConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/cells/crs-a255.toml");
    let mut config = vservo_config::Cell::load(&path, &[]).unwrap().joints;
    // Wall-time limits that survive a loaded two-core machine.
    config.timeouts.tpdo_window_ms = config.cycle_ms;
    config.timeouts.sdo_ms = 500;
    config.heartbeat.drive_consumer_ms = 2000;
    config.heartbeat.master_consumer_ms = 2000;
    // Longer than the 30 Hz period, so the slow phase stays fresh.
    config.stream.stale_cycles = 12;
    config.stream.stop_after_ms = 200;
    config
}

fn quantile(sorted: &[u64], q: f64) -> u64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn ms(ns: u64) -> f64 {
    ns as f64 * 1e-6
}

#[test]
fn sync_keeps_the_bus_period_whatever_the_camera_does() {
    let namespace = unique_name("joints", "bus-cycle");
    let config = config();
    let period = config.cycle_ns();
    let joints = config.joints.len();
    let clock = MonotonicClock;

    let bus = UserBus::new();
    let master_bus = bus.join();
    let mut observer = bus.join();
    let initial: Vec<f64> = config
        .joints
        .iter()
        .map(|joint| 0.5 * (joint.lower + joint.upper))
        .collect();
    let open = bus.clone();
    let drives = SimulatedJoints::spawn(
        &config,
        &initial,
        JointLag::new(0.02).unwrap(),
        Arc::new(MonotonicClock),
        move || Ok::<_, vservo_can::CanError>(open.join()),
    )
    .unwrap();
    let master = Master::bring_up(config.clone(), master_bus, Box::new(MonotonicClock)).unwrap();
    let mut driver = JointDriver::new(master);

    // The SYNCs as another bus member sees them (receive time).
    let syncs = Arc::new(Mutex::new(Vec::<u64>::new()));
    let done = Arc::new(AtomicBool::new(false));
    let watcher = {
        let (syncs, done) = (syncs.clone(), done.clone());
        std::thread::spawn(move || {
            let sync_id = CanId::standard(0x080).unwrap();
            while !done.load(Ordering::SeqCst) {
                if let Some(frame) = observer.receive(Duration::from_millis(20)).unwrap()
                    && frame.id() == Some(sync_id)
                {
                    syncs.lock().unwrap().push(monotonic_now_ns());
                }
            }
        })
    };

    let shutdown = Shutdown::install().unwrap();
    let driver_namespace = namespace.clone();
    let runner = std::thread::spawn(move || {
        let (node, _) = open_node("bus-cycle-joints").unwrap();
        let services = Services::new(&node, &driver_namespace);
        let set_points = services.joint_setpoints().unwrap().inlet().unwrap();
        let states = services.joint_states().unwrap().outlet().unwrap();
        let commands = services.joints_commands().unwrap().server().unwrap();
        let shutdown = Shutdown::install().unwrap();
        let supervisor = vservo_runtime::Supervisor::start().unwrap();
        let shown = vservo_joints::process::Shown::default();
        let stats = run_driver(
            &mut driver,
            &set_points,
            &states,
            &commands,
            &shutdown,
            &supervisor,
            &shown,
        )
        .unwrap();
        (stats, *driver.states())
    });

    let mut controller = Controller::open("bus-cycle-controller", &namespace, PATIENCE);
    let start = Instant::now();
    while controller.received.is_empty() {
        assert!(start.elapsed() < PATIENCE, "no joint state");
        std::thread::sleep(Duration::from_millis(2));
        controller.collect();
    }
    let initial_positions = controller.received[0].positions;
    // The drives wait in standby until the operator's enable, as `vservoctl enable` sends it.
    assert_eq!(
        controller.received[0].drives_mode,
        DrivesMode::Standby as u32
    );
    let (operator, _) = open_node("bus-cycle-operator").unwrap();
    let enable = Services::new(&operator, &namespace)
        .joints_commands()
        .unwrap()
        .client()
        .unwrap()
        .call(
            JointsRequest {
                command: JointsCommand::Enable as u32,
                ..JointsRequest::default()
            },
            PATIENCE,
        )
        .unwrap();
    assert_eq!(enable.accepted, 1, "{}", enable.reason.as_str());
    while controller.received.last().map(|s| s.drives_mode) != Some(DrivesMode::Operational as u32)
    {
        assert!(start.elapsed() < PATIENCE, "not enabled");
        std::thread::sleep(Duration::from_millis(2));
        controller.collect();
    }

    // Publish times by sequence (index 0 unused), and each phase's time span.
    let mut published = vec![0u64];
    let mut phase_spans = Vec::new();
    // At a phase unrelated to the driver's timer (3.7 ms after now).
    let mut next = monotonic_now_ns() + 3_700_000;
    for (period_ms, set_points) in PHASES {
        let frame_ns = (period_ms * 1e6).round() as u64;
        let begin = next;
        match set_points {
            Some(count) => {
                for _ in 0..count {
                    clock.sleep_until_ns(next);
                    let sequence = published.len() as u64;
                    let at =
                        controller.publish_over((0, 0), sequence, joints, INCREMENT_RAD, frame_ns);
                    published.push(at);
                    next += frame_ns;
                    controller.collect();
                }
            }
            // Three frames missing.
            None => next += 3 * frame_ns,
        }
        phase_spans.push((period_ms, set_points.is_some(), begin, next));
    }
    let sent = published.len() as u64 - 1;
    // Silence: hold, then the controlled stop.
    let start = Instant::now();
    while controller.received.last().map(|s| s.stream_state)
        != Some(JointStreamState::Stopped as u32)
    {
        assert!(start.elapsed() < PATIENCE, "the stream never stopped");
        std::thread::sleep(Duration::from_millis(5));
        controller.collect();
    }
    let stop_seen = controller.received.len();
    while controller.received.len() < stop_seen + 5 {
        std::thread::sleep(Duration::from_millis(5));
        controller.collect();
    }
    let received = std::mem::take(&mut controller.received);
    shutdown.request();
    let (stats, final_states) = runner.join().unwrap();
    done.store(true, Ordering::SeqCst);
    watcher.join().unwrap();
    let syncs = syncs.lock().unwrap().clone();
    println!("run: {stats}");

    // The cycles' nominal times: whole bus periods apart, never shifted by a set point (a
    // gap of several periods where states were not collected in time, or the machine
    // stalled past a deadline: skipped).
    for pair in received.windows(2) {
        let gap = pair[1].sample_time_ns - pair[0].sample_time_ns;
        assert!(
            gap >= period && gap.is_multiple_of(period),
            "cycles {gap} ns apart"
        );
    }
    println!(
        "{} cycles, {} deadlines skipped",
        final_states.cycle, final_states.bus.overruns
    );
    // The SYNCs a bus member received, per phase of the camera: their median is the bus
    // period, whatever the camera's.
    for (period_ms, sending, begin, end) in &phase_spans {
        let phase: Vec<u64> = syncs
            .iter()
            .copied()
            .filter(|t| t > begin && t < end)
            .collect();
        let mut intervals: Vec<u64> = phase.windows(2).map(|w| w[1] - w[0]).collect();
        intervals.sort_unstable();
        let p50 = quantile(&intervals, 0.5);
        println!(
            "camera {period_ms:.1} ms{}: {} SYNCs, interval min {:.3} p50 {:.3} p99 {:.3} max {:.3} ms",
            if *sending { "" } else { " (frames missing)" },
            phase.len(),
            ms(intervals[0]),
            ms(p50),
            ms(quantile(&intervals, 0.99)),
            ms(*intervals.last().unwrap())
        );
        assert!(
            p50 > period * 8 / 10 && p50 < period * 12 / 10,
            "SYNCs at the bus period while the camera runs at {period_ms} ms: {intervals:?}"
        );
    }

    // Each set point reaches the bus in the first cycle after it arrives (or with the next
    // ones when they came before that cycle: merged).
    let first_state_of = |sequence: u64| {
        received
            .iter()
            .find(|state| state.applied.sequence >= sequence)
            .copied()
    };
    let mut latencies = Vec::new();
    for sequence in 1..=sent {
        let state = first_state_of(sequence).expect("every set point is applied");
        latencies.push(state.write_time_ns - published[sequence as usize]);
    }
    latencies.sort_unstable();
    println!(
        "set point → first RPDO: p50 {:.3} ms p99 {:.3} ms max {:.3} ms (bus period {:.3} ms); {} merged",
        ms(quantile(&latencies, 0.5)),
        ms(quantile(&latencies, 0.99)),
        ms(*latencies.last().unwrap()),
        ms(period),
        stats.merged
    );
    assert!(quantile(&latencies, 0.5) < period, "{latencies:?}");

    let last_applied = received
        .iter()
        .position(|s| s.applied.sequence == sent)
        .unwrap();
    let holding = vservo_joints_rig::holds_then_stops(&received[last_applied..]);
    assert_eq!(holding as u64, u64::from(config.stream.stale_cycles));
    // No jump: the actual positions move by at most the velocity limit per cycle.
    for pair in received.windows(2) {
        for joint in 0..joints {
            let step = (pair[1].positions[joint] - pair[0].positions[joint]).abs();
            let bound = config.joints[joint].max_velocity * config.cycle_s() * 1.5;
            assert!(step <= bound, "joint {joint} stepped {step} rad");
        }
    }
    for joint in 0..joints.min(MAX_JOINTS) {
        assert!(final_states.velocity[joint] == 0.0);
        // Every increment counts: spread over its span, merged when several came in a cycle.
        let moved = final_states.commanded[joint] - initial_positions[joint];
        let commanded = sent as f64 * INCREMENT_RAD;
        assert!(
            (moved - commanded).abs() < 1e-6,
            "joint {joint} moved {moved}, {commanded} commanded"
        );
    }
    for amplifier in drives.amplifiers {
        amplifier.shut_down().unwrap();
    }
}
