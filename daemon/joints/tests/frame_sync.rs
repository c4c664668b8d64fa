//! The frame-synchronous bus cycle, in one process and in real time: `run_driver` on a thread
//! with simulated amplifiers on the in-process user-space bus, this test publishing set points
//! over iceoryx2 (a namespace of its own) and watching the SYNC frames on the bus.
//! (a) set points at a steady period and an arbitrary phase: the SYNCs follow them; (b) a
//! burst closer than the minimum spacing never gives closer SYNCs; (c) when they stop, the
//! timer takes over after period + grace and the stream holds, then stops, without a jump.
//! Exact assertions go by the cycles' nominal times (`sample_time_ns`) and by ordering;
//! wall-time figures are printed and only checked against generous bounds.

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
use vservo_messages::{JointStreamState, Services, Shutdown, monotonic_now_ns, open_node};
use vservo_sim::amplifier::cell::SimulatedJoints;
use vservo_test_support::unique_name;

const STEADY: u64 = 60;
const BURST: u64 = 5;
const INCREMENT_RAD: f64 = 0.002;
/// Only reached when the exchange is broken.
const PATIENCE: Duration = Duration::from_secs(30);

fn config() -> JointsConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/cells/crs-a255.toml");
    let mut config = vservo_config::Cell::load(&path, &[]).unwrap().joints;
    // Wall-time limits that survive a loaded two-core machine.
    config.timeouts.tpdo_window_ms = 200;
    config.timeouts.sdo_ms = 500;
    config.heartbeat.drive_consumer_ms = 2000;
    config.heartbeat.master_consumer_ms = 2000;
    config.stream.stale_cycles = 10;
    config.stream.stop_after_ms = 200;
    config.stream.frame_synchronous = true;
    config.stream.fallback_grace_us = Some(2_500);
    config.stream.min_sync_spacing_us = Some(5_000);
    config
}

fn quantile(sorted: &[u64], q: f64) -> u64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn ms(ns: u64) -> f64 {
    ns as f64 * 1e-6
}

#[test]
fn sync_follows_the_set_points_keeps_its_spacing_and_falls_back_to_the_timer() {
    let namespace = unique_name("joints", "frame-sync");
    let config = config();
    let period = config.cycle_ns();
    let grace = config.fallback_grace_ns();
    let spacing = config.min_sync_spacing_ns();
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
        let (node, _) = open_node("frame-sync-joints").unwrap();
        let services = Services::new(&node, &driver_namespace);
        let set_points = services.joint_setpoints().unwrap().inlet().unwrap();
        let states = services.joint_states().unwrap().outlet().unwrap();
        let shutdown = Shutdown::install().unwrap();
        let supervisor = vservo_runtime::Supervisor::start().unwrap();
        let shown = vservo_joints::process::Shown::default();
        let stats = run_driver(
            &mut driver,
            &set_points,
            &states,
            &shutdown,
            &supervisor,
            &shown,
        )
        .unwrap();
        (stats, *driver.states())
    });

    let mut controller = Controller::open("frame-sync-controller", &namespace, PATIENCE);
    let start = Instant::now();
    while controller.received.is_empty() {
        assert!(start.elapsed() < PATIENCE, "no joint state");
        std::thread::sleep(Duration::from_millis(2));
        controller.collect();
    }
    let initial_positions = controller.received[0].positions;

    // Publish times by sequence (index 0 unused).
    let mut published = vec![0u64; (STEADY + BURST + 1) as usize];
    let mut publish = |controller: &Controller, sequence: u64| {
        published[sequence as usize] = controller.publish((0, 0), sequence, joints, INCREMENT_RAD);
    };

    // (a) A steady period at a phase unrelated to the driver's timer (3.7 ms after now).
    let mut next = monotonic_now_ns() + 3_700_000;
    for sequence in 1..=STEADY {
        clock.sleep_until_ns(next);
        publish(&controller, sequence);
        next += period;
        controller.collect();
    }
    // (b) A burst: BURST set points within a fraction of the minimum spacing, one period on.
    clock.sleep_until_ns(next);
    for sequence in STEADY + 1..=STEADY + BURST {
        publish(&controller, sequence);
        clock.sleep_until_ns(monotonic_now_ns() + spacing / (4 * BURST));
        controller.collect();
    }
    // (c) Silence: the timer takes over; hold, then the controlled stop.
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

    // Every cycle was seen (the states are collected more often than the buffer fills).
    for pair in received.windows(2) {
        assert!(
            pair[1].sample_time_ns > pair[0].sample_time_ns,
            "states out of order or repeated"
        );
    }
    // (a) From the first set point on (it triggers its cycle while the stream is still
    // waiting), each is written right after it arrives, before the next one is published.
    let first_state_of = |sequence: u64| {
        received
            .iter()
            .find(|state| state.applied.sequence == sequence)
            .copied()
    };
    let mut latencies = Vec::new();
    let mut in_time = 0;
    for sequence in 1..=STEADY {
        let state = first_state_of(sequence).expect("every steady set point is applied");
        let latency = state.write_time_ns - published[sequence as usize];
        latencies.push(latency);
        if sequence == STEADY || state.write_time_ns < published[sequence as usize + 1] {
            in_time += 1;
        }
    }
    latencies.sort_unstable();
    let steady_syncs: Vec<u64> = syncs
        .iter()
        .copied()
        .filter(|t| *t > published[1] && *t < published[STEADY as usize])
        .collect();
    let mut intervals: Vec<u64> = steady_syncs.windows(2).map(|w| w[1] - w[0]).collect();
    intervals.sort_unstable();
    println!(
        "steady: arrival → CAN write p50 {:.3} ms p99 {:.3} ms max {:.3} ms; SYNC spacing \
         min {:.3} p50 {:.3} max {:.3} ms ({} SYNCs); {in_time}/{} written before the next",
        ms(quantile(&latencies, 0.5)),
        ms(quantile(&latencies, 0.99)),
        ms(*latencies.last().unwrap()),
        ms(intervals[0]),
        ms(quantile(&intervals, 0.5)),
        ms(*intervals.last().unwrap()),
        steady_syncs.len(),
        STEADY,
    );
    assert!(quantile(&latencies, 0.5) < period / 4, "{latencies:?}");
    // The session's first set point has a cycle of its own (the loop above found its state),
    // at once or, if the waiting stream's timer cycle came just before it, at the minimum
    // spacing after that one; before the next set point either way.
    let first = first_state_of(1).unwrap();
    assert!(
        first.write_time_ns - published[1] < spacing + period / 4
            && first.write_time_ns < published[2],
        "the first set point was written {:.3} ms after it was published",
        ms(first.write_time_ns - published[1])
    );
    assert!(
        in_time as f64 >= 0.9 * STEADY as f64,
        "only {in_time} set points written before the next one"
    );
    let spacing_p50 = quantile(&intervals, 0.5);
    assert!(
        spacing_p50 > period * 8 / 10 && spacing_p50 < period * 12 / 10,
        "SYNCs follow the 100 Hz set points: {intervals:?}"
    );
    assert!(
        stats.triggered >= STEADY,
        "cycles triggered by set points: {stats}"
    );

    // (b) and everywhere: the cycles' nominal times are never closer than the spacing (the
    // master sends SYNC after its cycle starts, so this bounds the SYNCs as well); the
    // burst was merged, its freshest set point applied (with the sum of its increments).
    for pair in received.windows(2) {
        let gap = pair[1].sample_time_ns - pair[0].sample_time_ns;
        assert!(gap >= spacing, "two cycles {gap} ns apart");
    }
    let mut bus_gaps: Vec<u64> = syncs.windows(2).map(|w| w[1] - w[0]).collect();
    bus_gaps.sort_unstable();
    println!(
        "closest SYNCs as received by a bus member (its own scheduling delays included): \
         {:.3} ms (minimum spacing {:.3} ms)",
        ms(bus_gaps[0]),
        ms(spacing)
    );
    assert!(
        first_state_of(STEADY + BURST).is_some(),
        "the freshest set point of the burst is applied"
    );
    let burst_cycles = received
        .iter()
        .filter(|s| s.applied.sequence > STEADY && s.applied.sequence <= STEADY + BURST)
        .filter(|s| s.write_time_ns >= published[STEADY as usize + 1])
        .map(|s| s.applied.sequence)
        .collect::<std::collections::BTreeSet<_>>();
    println!("burst of {BURST}: applied {burst_cycles:?}");
    assert!(
        burst_cycles.len() < BURST as usize,
        "a burst is merged: {burst_cycles:?}"
    );
    assert!(stats.merged >= 1, "{stats}");

    // (c) The first cycle without a set point runs one period plus the grace after the last
    // triggered one, then the timer runs every period; Fresh → Holding → Stopped.
    let last_applied = received
        .iter()
        .position(|s| s.applied.sequence == STEADY + BURST)
        .unwrap();
    let fallback = received[last_applied + 1];
    let takeover = fallback.sample_time_ns - received[last_applied].sample_time_ns;
    println!(
        "timer took over {:.3} ms after the last triggered cycle (period + grace = {:.3} ms)",
        ms(takeover),
        ms(period + grace)
    );
    // Exactly period + grace, unless the machine stalled past whole periods (then skipped).
    assert!(
        takeover >= period + grace && (takeover - period - grace).is_multiple_of(period),
        "{takeover} ns"
    );
    for pair in received[last_applied + 1..].windows(2) {
        let gap = pair[1].sample_time_ns - pair[0].sample_time_ns;
        assert!(
            gap >= period && gap.is_multiple_of(period),
            "timer cycles {gap} ns apart"
        );
    }
    let holding = vservo_joints_rig::holds_then_stops(&received[last_applied..]);
    assert_eq!(holding as u64, u64::from(config.stream.stale_cycles));
    // No jump: the actual positions move by at most the velocity limit per cycle, and the
    // joints rest where the command does.
    for pair in received.windows(2) {
        for joint in 0..joints {
            let step = (pair[1].positions[joint] - pair[0].positions[joint]).abs();
            let bound = config.joints[joint].max_velocity * config.cycle_s() * 1.5;
            assert!(step <= bound, "joint {joint} stepped {step} rad");
        }
    }
    for joint in 0..joints.min(MAX_JOINTS) {
        assert!(final_states.velocity[joint] == 0.0);
        // Every increment counts: the burst's are merged into one cycle, not dropped.
        let moved = final_states.commanded[joint] - initial_positions[joint];
        let commanded = (STEADY + BURST) as f64 * INCREMENT_RAD;
        assert!(
            (moved - commanded).abs() < 1e-6,
            "joint {joint} moved {moved}, {commanded} commanded"
        );
    }
    for amplifier in drives.amplifiers {
        amplifier.shut_down().unwrap();
    }
}
