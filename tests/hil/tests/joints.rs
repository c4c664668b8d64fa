//! The joint interface on vcan in the guest: the cell scenarios of the host suite
//! (`vservo_joints_rig::scenarios`, tests/joints-rig) on SocketCAN, and a `candump -L` log of a run checked
//! against the protocol (CiA 301/402 as docs/joints.md describes it). Assertions on the log are by order
//! and counts; timing only with tolerance for TCG stalls.

#![allow(clippy::needless_range_loop)] // joint indices address parallel arrays

use std::collections::BTreeMap;
use std::sync::Arc;

use vservo_can::SocketCanTransport;
use vservo_hil_tests::candump_log::{self, CandumpLog};
use vservo_hil_tests::{BUS_A, exclusive_devices, require_can};
use vservo_joints::MAX_JOINTS;
use vservo_joints::clock::MonotonicClock;
use vservo_joints::driver::JointDriver;
use vservo_joints::master::Master;
use vservo_joints_rig::scenarios;
use vservo_math::robot::JointLag;
use vservo_sim::amplifier::cell::SimulatedJoints;

/// Wall time for the TPDOs of one SYNC: generous, the TCG guest stalls for 70-150 ms.
const WINDOW_MS: u64 = 1000;

fn vcan() -> impl FnMut() -> SocketCanTransport + Clone + 'static {
    || SocketCanTransport::open(BUS_A).unwrap()
}

macro_rules! on_vcan {
    ($($name:ident => $scenario:ident($config:literal);)*) => {$(
        #[test]
        fn $name() {
            if !require_can(BUS_A) {
                return;
            }
            let _devices = exclusive_devices();
            scenarios::$scenario($config, WINDOW_MS, vcan());
        }
    )*};
}

on_vcan! {
    joints_bring_up_five_drives_on_vcan => brings_up_every_drive("crs-a255.toml");
    joints_bring_up_six_drives_on_vcan => brings_up_every_drive("crs-a465.toml");
    joints_follow_a_trajectory_on_vcan => follows_a_trajectory("crs-a465.toml");
    joints_detect_injected_faults_on_vcan => detects_injected_faults_and_recovers("crs-a465.toml");
    joints_detect_a_following_error_on_vcan => detects_a_following_error("crs-a255.toml");
    joints_bring_up_reports_refusals_on_vcan => bring_up_reports_refusals("crs-a255.toml");
    joints_drives_stop_without_master_on_vcan => drives_stop_when_the_master_falls_silent("crs-a465.toml");
    joints_quick_stop_by_controlword_on_vcan => quick_stop_by_controlword("crs-a255.toml");
    joints_apply_increments_in_full_on_vcan => a_stream_of_increments_is_applied_in_full("crs-a465.toml");
    joints_count_late_answers_once_per_cycle_on_vcan => late_answers_count_once_per_cycle("crs-a465.toml");
    joints_count_answers_queued_while_the_master_stalled_on_vcan => answers_queued_while_the_master_stalled_count("crs-a465.toml");
    joints_refuse_an_implausible_set_point_on_vcan => an_implausible_set_point_is_refused_and_the_arm_stops("crs-a465.toml");
    joints_bring_up_configures_real_drives_on_vcan => bring_up_configures_real_drives("crs-a255.toml");
    joints_a_restarted_driver_leaves_a_faulted_drive_disabled_on_vcan => a_restarted_driver_leaves_a_faulted_drive_disabled("crs-a255.toml");
    joints_bus_errors_are_seen_and_bus_off_faults_on_vcan => bus_errors_are_seen_and_bus_off_faults("crs-a255.toml");
    joints_a_foreign_master_faults_on_vcan => a_foreign_master_faults("crs-a255.toml");
    joints_homing_references_the_joints_on_vcan => homing_references_the_joints_before_they_may_servo("crs-a255.toml");
}

#[test]
fn joints_candump_log_follows_the_spec() {
    if !require_can(BUS_A) {
        return;
    }
    let _devices = exclusive_devices();
    let log_path = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("joints-candump.log");
    let candump = CandumpLog::start(BUS_A, &[], &log_path).expect("candump (can-utils) is needed");

    // The TPDO window only matters when a TPDO is late; under TCG a 6-drive reply can take
    // longer than the cycle, and a missing-TPDO fault is not what this test is about.
    let mut config = scenarios::config("crs-a465.toml", WINDOW_MS);
    // Heartbeat times that survive TCG stalls; the cycle and COB-IDs are the real ones.
    config.heartbeat.master_producer_ms = 100;
    config.heartbeat.drive_producer_ms = 100;
    config.heartbeat.drive_consumer_ms = 2000;
    config.heartbeat.master_consumer_ms = 2000;
    // Wall-time waits of bring-up on the real clock: longer than any TCG stall.
    config.timeouts.sdo_ms = 2000;
    config.timeouts.transition_ms = 2000;
    let initial = scenarios::initial_positions(&config);
    let master_bus = SocketCanTransport::open(BUS_A).unwrap();
    let drives = SimulatedJoints::spawn(
        &config,
        &initial,
        JointLag::new(0.02).unwrap(),
        Arc::new(MonotonicClock),
        || SocketCanTransport::open(BUS_A),
    )
    .unwrap();
    let mut master =
        Master::bring_up(config.clone(), master_bus, Box::new(MonotonicClock)).unwrap();
    master.run_until_enabled().unwrap();
    let bring_up_cycles = master.stats().cycles;
    let mut driver = JointDriver::new(master);
    let n = config.joints.len();
    let mut commanded: Vec<[i32; MAX_JOINTS]> = Vec::new();
    let mut faults = Vec::new();
    for k in 0..300u64 {
        let mut goal = [0.0; MAX_JOINTS];
        for joint in 0..n {
            goal[joint] = initial[joint] + 0.2 * (k as f64 * 0.02).sin();
        }
        let states = scenarios::track(&mut driver, &goal);
        let mut counts = [0; MAX_JOINTS];
        for joint in 0..n {
            counts[joint] = config.joints[joint].to_counts(states.commanded[joint]);
        }
        commanded.push(counts);
        if let Some(fault) = states.fault {
            faults.push(fault);
        }
    }
    let total_cycles = driver.master().stats().cycles;
    let latency = driver.states().latency;
    drop(driver);
    drop(drives);
    let frames = candump.finish().unwrap();
    eprintln!(
        "candump log: {} ({} cycles, faults {:?}, capture→write latency mean {:.3} ms max {:.3} ms)",
        log_path.display(),
        total_cycles,
        faults.first(),
        latency.mean_ns() / 1e6,
        latency.max_ns as f64 / 1e6
    );

    let nodes: Vec<u32> = config.joints.iter().map(|j| u32::from(j.node_id)).collect();
    let master_heartbeat = 0x700 + u32::from(config.heartbeat.master_node_id);

    // COB-IDs and DLCs of the predefined connection set.
    for frame in &frames {
        let (base, node) = (frame.id & 0x780, frame.id & 0x7f);
        let expected_dlc = match (base, node) {
            (0x000, 0) => 2,
            (0x080, 0) => 0,
            (0x080, n) if nodes.contains(&n) => 8,
            (0x180 | 0x200, n) if nodes.contains(&n) => 6,
            (0x580 | 0x600, n) if nodes.contains(&n) => 8,
            (0x700, n) if nodes.contains(&n) => 1,
            _ if frame.id == master_heartbeat => 1,
            _ => panic!("unexpected COB-ID {:#05x} in {frame:?}", frame.id),
        };
        assert_eq!(frame.data.len(), expected_dlc, "{frame:?}");
    }

    // Cycles: between two SYNCs exactly one RPDO per node, with the commanded target.
    let syncs = candump_log::syncs(&frames);
    assert_eq!(syncs.len() as u64, total_cycles, "one SYNC per cycle");
    let mut previous = 0;
    for (cycle, &sync) in syncs.iter().enumerate() {
        let mut rpdos = BTreeMap::new();
        for frame in &frames[previous..sync] {
            if frame.id & 0x780 == 0x200 {
                assert!(rpdos.insert(frame.id & 0x7f, frame.data.clone()).is_none());
            }
        }
        assert_eq!(
            rpdos.keys().copied().collect::<Vec<_>>(),
            nodes,
            "cycle {cycle}"
        );
        if let Some(counts) = (cycle as u64)
            .checked_sub(bring_up_cycles)
            .and_then(|k| commanded.get(k as usize))
        {
            for (joint, node) in nodes.iter().enumerate() {
                let data = &rpdos[node];
                let target = i32::from_le_bytes([data[2], data[3], data[4], data[5]]);
                assert_eq!(target, counts[joint], "cycle {cycle} node {node}");
            }
        }
        previous = sync + 1;
    }

    // Each drive's i-th TPDO answers the i-th SYNC: it comes after it.
    for &node in &nodes {
        let tpdos: Vec<usize> = (0..frames.len())
            .filter(|&i| frames[i].id == 0x180 + node)
            .collect();
        assert!(
            tpdos.len() + 1 >= syncs.len(),
            "node {node}: {} TPDOs",
            tpdos.len()
        );
        for (i, &tpdo) in tpdos.iter().enumerate() {
            assert!(
                tpdo > syncs[i],
                "node {node}: TPDO {i} before its SYNC: {:?}",
                &frames[tpdo.saturating_sub(8)..(syncs[i] + 8).min(frames.len())]
            );
        }
    }

    // SYNC period: absolute deadlines never run the cycle faster than configured, neither
    // typically nor on average. How much slower a busy guest runs it (its stalls, a 6-drive
    // reply longer than the cycle under TCG) is the machine's, not the driver's: printed, not
    // judged (the cell bench measures the bus cycle on the host, docs/benchmarks.md).
    let driver_syncs = &syncs[bring_up_cycles as usize..];
    let mut intervals: Vec<f64> = driver_syncs
        .windows(2)
        .map(|w| frames[w[1]].time_s - frames[w[0]].time_s)
        .collect();
    let span = frames[*driver_syncs.last().unwrap()].time_s - frames[driver_syncs[0]].time_s;
    let mean = span / intervals.len() as f64;
    intervals.sort_by(f64::total_cmp);
    let median = intervals[intervals.len() / 2];
    let period = config.cycle_s();
    eprintln!(
        "SYNC: {} intervals, median {:.3} ms, mean {:.3} ms, max {:.3} ms",
        intervals.len(),
        median * 1e3,
        mean * 1e3,
        intervals.last().unwrap() * 1e3
    );
    assert!(
        median >= 0.95 * period,
        "median {median} s, cycle {period} s"
    );
    assert!(mean >= 0.95 * period, "mean {mean} s, cycle {period} s");

    // The same log read by code we did not write (python-can's candump reader,
    // python-canopen's tables): the same SYNCs, every cycle complete, every SDO answered.
    let output = std::process::Command::new(vservo_hil_tests::peers_python())
        .arg(vservo_hil_tests::peer_script("decode_candump.py"))
        .arg(&log_path)
        .arg("--nodes")
        .arg(
            nodes
                .iter()
                .map(|n| n.to_string())
                .collect::<Vec<_>>()
                .join(","),
        )
        .arg("--master")
        .arg(config.heartbeat.master_node_id.to_string())
        .arg("--between")
        .arg(format!(
            "{:#x},{:#x}",
            candump_log::START_MARKER,
            candump_log::END_MARKER
        ))
        .output()
        .expect("the decoder runs");
    let text = String::from_utf8_lossy(&output.stdout);
    let report: serde_json::Value =
        serde_json::from_str(text.trim()).unwrap_or_else(|error| panic!("{error}: {text:?}"));
    eprintln!("independent decoder: {report}");

    assert!(output.status.success(), "{}", report["problems"]);
    assert_eq!(report["syncs"], syncs.len());
    assert_eq!(report["cycles_checked"], syncs.len() - 1);
    assert_eq!(report["sdo_aborts"], 0);
    assert!(report["sdo_requests"].as_u64().unwrap() > 0);
    assert_eq!(
        report["nmt_commands"][0][0], "RESET COMMUNICATION",
        "bring-up resets communication first"
    );
    for node in &nodes {
        assert_eq!(
            report["heartbeats"][node.to_string()],
            "OPERATIONAL",
            "node {node}"
        );
    }
    assert_eq!(
        report["heartbeats"][config.heartbeat.master_node_id.to_string()],
        "OPERATIONAL"
    );
}
