//! The simulated cell end to end in the guest, every process separate (`vservo up --sim`
//! through the launcher library, the release binaries), with the joint driver and the cell's
//! simulated amplifiers on **vcan0** and a real `candump -L vcan0` alongside. The cell is
//! judged by its ground truth (tests/closed-loop: the same scenarios as on the host), the
//! bus by the candump log: every cycle carries one RPDO per drive and is answered by one
//! TPDO of each, no EMCY, no SDO or NMT while servoing, and the RPDO targets move to the
//! joints the arm settles at.
//!
//! Under TCG the guest is about ten times slower than the host and stalls for 70–150 ms now
//! and then, so the cell runs at [`RATE_HZ`] (every period scaled alike) with time-outs that
//! ride through a stall of [`STALL_TOLERANCE`] (`CellSetup`, docs/testing.md). Assertions go
//! by cycles, frames and events; wall time only bounds a hang. Figures are printed: frames
//! published against the camera's ticks, skipped cell deadlines, the driver's missed cycles.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use vservo_closed_loop_tests::analysis::{Approach, CONVERGED, approach};
use vservo_closed_loop_tests::scenarios::{self, Settled};
use vservo_closed_loop_tests::{Cell, CellBus, CellSetup, Record};
use vservo_hil_tests::candump_log::{self, CandumpLog, LoggedFrame};
use vservo_hil_tests::{BUS_A, exclusive_devices, require_can};
use vservo_joints::cob::Cob;
use vservo_joints::config::JointsConfig;
use vservo_joints::pdo::{Rpdo1, Tpdo1};
use vservo_messages::JointStreamState;

/// The cell's rate in the guest (shipped: 100 Hz): frames, tracker and control period, bus
/// cycle (40 ms) and truth.
const RATE_HZ: f64 = 25.0;
/// Stalls the cell's time-outs ride through (heartbeats, TPDO misses, stale streams).
const STALL_TOLERANCE: Duration = Duration::from_secs(1);
/// Bounds a hang only: the laws settle in about 1.5 s of cell time.
const CONVERGE_TIMEOUT: Duration = Duration::from_secs(120);
/// The last RPDO target of each drive is the joint the arm settled at, within this (rad):
/// at rest the drives' lag leaves nothing between target and actual but rounding.
const SETTLED_TARGET_RAD: f64 = 1e-4;

/// target/release beside this binary's target/<profile>/deps, where run-suite builds the
/// process binaries (optimised: a debug camera cannot render even on the host at speed).
fn release_binaries() -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    let target = exe
        .ancestors()
        .nth(3)
        .expect("test binary in target/<profile>/deps");
    let release = target.join("release");
    // The launcher names any binary missing there.
    assert!(
        release.is_dir(),
        "{release:?} is missing: tests/hil/run-suite builds the cell's release binaries \
         (tests/closed-loop/build-binaries)"
    );
    release
}

/// What the bus log of one run shows.
#[derive(Debug)]
struct BusLog {
    frames: Vec<LoggedFrame>,
    syncs: Vec<usize>,
    /// Per SYNC after the first: the RPDO1 of each node sent since the previous SYNC.
    cycles: Vec<BTreeMap<u8, Rpdo1>>,
}

/// Checks the log of a run as the CANopen cycle of docs/joints.md: only SYNC, the drives'
/// RPDO1/TPDO1 and heartbeats (no EMCY, no SDO, no NMT); between two SYNCs exactly one RPDO1
/// per drive; each drive's i-th TPDO1 after the i-th SYNC and an answer to (nearly) every
/// SYNC. Returns the log split into cycles.
fn check_cycles(frames: Vec<LoggedFrame>, nodes: &[u8], master_node: u8) -> BusLog {
    for frame in &frames {
        let cob = frame.frame().map_or(Cob::Other, |f| Cob::of(&f));
        match cob {
            Cob::Sync => assert!(frame.data.is_empty(), "{frame:?}"),
            Cob::Rpdo1(n) | Cob::Tpdo1(n) if nodes.contains(&n) => {
                assert_eq!(frame.data.len(), 6, "{frame:?}")
            }
            Cob::Heartbeat(n) if nodes.contains(&n) || n == master_node => {
                assert_eq!(frame.data, [0x05], "not operational: {frame:?}")
            }
            Cob::Emergency(n) => panic!("EMCY of node {n} while servoing: {frame:?}"),
            other => panic!("unexpected frame while servoing ({other:?}): {frame:?}"),
        }
    }
    let syncs = candump_log::syncs(&frames);
    assert!(syncs.len() > 10, "only {} SYNCs in the log", syncs.len());
    let mut cycles = Vec::new();
    for pair in syncs.windows(2) {
        let mut rpdos = BTreeMap::new();
        for frame in &frames[pair[0] + 1..pair[1]] {
            if let Some(Cob::Rpdo1(node)) = frame.frame().map(|f| Cob::of(&f)) {
                let rpdo = frame.frame().and_then(|f| Rpdo1::decode(node, &f)).unwrap();
                assert!(
                    rpdos.insert(node, rpdo).is_none(),
                    "two RPDO1 of node {node} in one cycle at {frame:?}"
                );
            }
        }
        assert_eq!(
            rpdos.keys().copied().collect::<Vec<_>>(),
            nodes,
            "the cycle before the SYNC at {:?}",
            frames[pair[1]]
        );
        cycles.push(rpdos);
    }
    for &node in nodes {
        // The TPDOs answering SYNCs of the log (an answer to a SYNC before the log's start
        // comes before its first SYNC).
        let tpdos: Vec<usize> = (syncs[0]..frames.len())
            .filter(|&i| {
                frames[i]
                    .frame()
                    .and_then(|f| Tpdo1::decode(&f))
                    .is_some_and(|(n, _)| n == node)
            })
            .collect();
        assert!(
            tpdos.len() + 1 >= syncs.len() && tpdos.len() <= syncs.len(),
            "node {node}: {} TPDO1 for {} SYNCs",
            tpdos.len(),
            syncs.len()
        );
        for (i, &tpdo) in tpdos.iter().enumerate() {
            assert!(
                tpdo > syncs[i],
                "node {node}: TPDO {i} before its SYNC at {:?}",
                frames[syncs[i]]
            );
        }
    }
    BusLog {
        frames,
        syncs,
        cycles,
    }
}

impl BusLog {
    /// The drives' RPDO targets per cycle (rad), from cycle `from` on.
    fn targets(&self, joints: &JointsConfig, from: usize) -> Vec<Vec<f64>> {
        self.cycles[from..]
            .iter()
            .map(|cycle| {
                joints
                    .joints
                    .iter()
                    .map(|joint| joint.to_rad(cycle[&joint.node_id].target))
                    .collect()
            })
            .collect()
    }

    /// SYNC intervals (s): median and largest.
    fn sync_intervals(&self) -> (f64, f64) {
        let mut intervals: Vec<f64> = self
            .syncs
            .windows(2)
            .map(|w| self.frames[w[1]].time_s - self.frames[w[0]].time_s)
            .collect();
        intervals.sort_by(f64::total_cmp);
        (
            intervals[intervals.len() / 2],
            *intervals.last().unwrap_or(&0.0),
        )
    }
}

/// Pace figures of a run from the record since `since`.
fn print_pace(what: &str, record: &Record, since: Instant, period_s: f64, log: &BusLog) {
    let frames = record.frames_since(since);
    let (first, last) = (frames.first().unwrap(), frames.last().unwrap());
    let ticks = last.sequence - first.sequence + 1;
    let dropped: u64 = frames[1..]
        .iter()
        .map(|f| u64::from(f.dropped_before))
        .sum();
    let truths = record.truths_since(since);
    let cell_cycles = (truths.last().unwrap().time_ns - truths[0].time_ns) as f64 * 1e-9 / period_s;
    let states = record.states_since(since);
    let missed = states.last().unwrap().missed_cycles - states.first().unwrap().missed_cycles;
    let setpoints = record.setpoints_since(since);
    let (median, largest) = log.sync_intervals();
    println!(
        "{what} pace: {} frames published of {ticks} camera ticks ({:.0} %, {dropped} dropped by the source); \
         {} truths over {:.0} cell periods; {} set points; {} joint states, {missed} missed bus cycles; \
         candump: {} SYNCs, interval median {:.1} ms, largest {:.1} ms (cycle {:.0} ms)",
        frames.len(),
        100.0 * frames.len() as f64 / ticks as f64,
        truths.len(),
        cell_cycles + 1.0,
        setpoints.len(),
        states.len(),
        log.syncs.len(),
        median * 1e3,
        largest * 1e3,
        period_s * 1e3
    );
}

/// The driver never faulted or stopped the stream while servoing.
fn check_driver_states(record: &Record, since: Instant) {
    for state in record.states_since(since) {
        assert_eq!(state.fault_bits, 0, "a drive faulted: {state:?}");
        assert_ne!(
            state.stream,
            Some(JointStreamState::Stopped),
            "the set-point stream went stale: {state:?}"
        );
    }
}

/// The RPDO targets approach the joints `settled` ends at; the last is on them.
fn check_approach(what: &str, targets: &[Vec<f64>], settled: &Settled) -> Approach {
    let joints = &settled.last.joints[..targets[0].len()];
    let figures = approach(targets.iter().map(Vec::as_slice), joints).unwrap();
    println!(
        "{what}: RPDO targets {:.4} rad from the settled joints at the start, {:.6} rad at the end, \
         largest move away {:.6} rad, over {} cycles",
        figures.start,
        figures.end,
        figures.largest_retreat,
        targets.len()
    );
    assert!(
        figures.start > 0.01,
        "{what}: the arm hardly moved: {figures:?}"
    );
    assert!(
        figures.end <= SETTLED_TARGET_RAD,
        "{what}: the last RPDO targets are {} rad off the settled joints",
        figures.end
    );
    figures
}

/// The guest's cell: vcan0, the guest rate and stall tolerance, the release binaries.
fn guest_setup<'a>(name: &'a str, binaries: &'a Path) -> CellSetup<'a> {
    CellSetup {
        bus: CellBus::SocketCan(BUS_A),
        rate_hz: Some(RATE_HZ),
        stall_tolerance: Some(STALL_TOLERANCE),
        bin_dir: Some(binaries),
        ..CellSetup::named(name)
    }
}

/// Brings the cell up on vcan0 with candump alongside (from the moment the drives are
/// operational), runs `scenario`, and returns its result with the checked log.
fn on_vcan<T>(
    name: &str,
    scenario: impl FnOnce(&Cell, &mut CandumpLog) -> T,
) -> Option<(T, BusLog, JointsConfig)> {
    if !require_can(BUS_A) {
        return None;
    }
    let _devices = exclusive_devices();
    let binaries = release_binaries();
    let cell = Cell::up(&guest_setup(name, &binaries)).unwrap();
    let joints = JointsConfig::load(&cell.files().joints_toml).unwrap();
    let log_path = std::env::temp_dir().join(format!("closed-loop-{name}.candump"));
    // A receive buffer that holds seconds of this bus: candump is descheduled at times.
    let mut candump = CandumpLog::start(BUS_A, &["-r", "4194304"], &log_path).unwrap();
    let result = scenario(&cell, &mut candump);
    let frames = candump.finish().unwrap();
    println!("{name}: {} frames in {}", frames.len(), log_path.display());
    let nodes: Vec<u8> = joints.joints.iter().map(|j| j.node_id).collect();
    let log = check_cycles(frames, &nodes, joints.heartbeat.master_node_id);
    assert!(!cell.has_ended(), "a process of the cell ended");
    cell.stop().unwrap();
    let _ = std::fs::remove_file(&log_path);
    Some((result, log, joints))
}

fn converges_on_vcan(law: &str) {
    let Some(((run, record), log, joints)) = on_vcan(&format!("vcan-{law}"), |cell, _| {
        let run = scenarios::servo_under(cell, law, CONVERGE_TIMEOUT)
            .unwrap_or_else(|error| panic!("{error}"));
        (run, cell.record().unwrap().clone())
    }) else {
        return;
    };
    check_driver_states(&record, run.started);
    print_pace(law, &record, run.started, 1.0 / RATE_HZ, &log);
    let error = run.settled.final_error;
    println!(
        "{law} on vcan0 at {RATE_HZ} Hz: settled within {:.1} mm / {:.1} mrad after {:.2} s ({} truths); \
         final true error {:.3} mm, {:.3} mrad",
        CONVERGED.translation_cm * 10.0,
        CONVERGED.rotation_rad * 1e3,
        run.settled.after.as_secs_f64(),
        run.settled.truths,
        error.translation_cm * 10.0,
        error.rotation_rad * 1e3
    );
    check_approach(law, &log.targets(&joints, 0), &run.settled);
}

#[test]
fn pbvs_converges_on_vcan_with_candump() {
    converges_on_vcan("pbvs");
}
