//! The simulated cell end to end in the guest, every process separate (`vservo up --sim`
//! through the launcher library, the release binaries), with the joint driver and the cell's
//! simulated amplifiers on **vcan0** and a real `candump -L vcan0` alongside. The cell is
//! judged by its ground truth (tests/closed-loop: the same scenarios as on the host), the
//! bus by the candump log: every cycle carries one RPDO per drive and is answered by one
//! TPDO of each, no EMCY, no SDO or NMT while servoing, and the RPDO targets move to the
//! joints the arm settles at.
//!
//! Under TCG the guest is about ten times slower than the host and stalls now and then (up
//! to about 1 s on a loaded machine), so the cell runs at [`rate_hz`] in slow motion (every
//! period longer and every motion slower by the same factor, `CellSetup::rate_hz`) with
//! time-outs that ride through a stall of [`stall_tolerance`] (`CellSetup`,
//! docs/testing.md). Assertions go by cycles, frames and events; wall time only bounds a
//! hang. Figures are printed: frames published against the camera's ticks, skipped cell
//! deadlines, the driver's missed cycles, how late the drives answered the SYNCs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use vservo_canopen::cob::Cob;
use vservo_canopen::nmt::{self, NmtCommand};
use vservo_canopen::pdo::{Rpdo1, Tpdo1};
use vservo_closed_loop_tests::analysis::{
    Approach, CONVERGED, DRIVE_COUNT_RAD as COUNT, approach, commanded_speeds, speed, stop_figures,
};
use vservo_closed_loop_tests::scenarios::{self, KillEvent, Settled};
use vservo_closed_loop_tests::{Cell, CellBus, CellSetup, Record};
use vservo_hil_tests::candump_log::{self, CandumpLog, LoggedFrame};
use vservo_hil_tests::{BUS_A, exclusive_devices, require_can, speed_factor};
use vservo_joints::config::JointsConfig;
use vservo_messages::JointStreamState;

/// The cell's rate in the guest at speed factor 1 (shipped: 100 Hz): frames, tracker and
/// control period, bus cycle (50 ms) and truth, and its motion ten times slower. A guest of
/// factor 1 renders about 11 frames/s: at 10 Hz the camera keeps up with most ticks.
const BASE_RATE_HZ: f64 = 10.0;
/// Stalls the cell's time-outs ride through at factor 1 (heartbeats, TPDO misses, stale
/// streams): the sim cell was measured late by up to 0.96 s on a loaded machine, and 1 s let
/// a simulated drive's heartbeat consumer trip during the bring-up.
const BASE_STALL_TOLERANCE: Duration = Duration::from_secs(2);
/// Bounds a hang only, at factor 1: the laws settle in about 15 s of cell time at 10 Hz.
const BASE_CONVERGE_TIMEOUT: Duration = Duration::from_secs(120);

/// The cell's rate in this guest.
fn rate_hz() -> f64 {
    BASE_RATE_HZ / speed_factor()
}

fn stall_tolerance() -> Duration {
    BASE_STALL_TOLERANCE.mul_f64(speed_factor())
}

fn converge_timeout() -> Duration {
    BASE_CONVERGE_TIMEOUT.mul_f64(speed_factor())
}

/// Marker frames of the log besides candump_log's start and end (ids no node uses, like
/// those): the cell is up and the scenario begins; the scenario ended (the cell still runs).
const SERVO_MARKER: u16 = 0x7ec;
const SERVO_END_MARKER: u16 = 0x7eb;
const RETARGET_MARKER: u16 = 0x7ed;
/// Sent just before `stop` in the stop scenario.
const STOP_MARKER: u16 = 0x7ea;
/// The kill scenarios: just before the SIGKILL, once the victim is restarted, and just
/// before the `start` after it.
const KILL_MARKER: u16 = 0x7e9;
const RESTARTED_MARKER: u16 = 0x7e8;
const RESUME_MARKER: u16 = 0x7e7;
const MARKERS: [u16; 7] = [
    SERVO_MARKER,
    SERVO_END_MARKER,
    RETARGET_MARKER,
    STOP_MARKER,
    KILL_MARKER,
    RESTARTED_MARKER,
    RESUME_MARKER,
];

/// The last RPDO target of each drive is the joint the arm settled at, within this (rad). At
/// rest the drives' lag leaves nothing between target and actual but rounding; in slow motion
/// (the guest, gains ÷ 10) the law is still closing its last fraction of a millimetre at the
/// end of the hold: measured up to 1.1e-4 rad (HVS, 2026-12-18). 2e-4 rad is 0.1 mm at the
/// arm's 50 cm reach, a tenth of the settle tolerance.
const SETTLED_TARGET_RAD: f64 = 2e-4;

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
    /// The servo part: from the servo marker to the servo end marker.
    frames: Vec<LoggedFrame>,
    syncs: Vec<usize>,
    /// Per SYNC after the first: the RPDO1 of each node sent since the previous SYNC.
    cycles: Vec<BTreeMap<u8, Rpdo1>>,
    /// Per node: how each TPDO1 answered its SYNC, over the whole log.
    answers: BTreeMap<u8, Answers>,
}

/// How one drive answered the SYNCs after its NMT start.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Answers {
    syncs: usize,
    tpdos: usize,
    /// The most SYNCs sent but not yet answered when an answer came (1: always answered
    /// before the next SYNC).
    most_owed: usize,
    /// SYNCs of before the servo marker still unanswered at it: the TPDOs a count that
    /// began at the marker would find without a SYNC.
    owed_at_servo_marker: usize,
}

/// A part of the log as candump lines (with the index), for a failure message.
fn excerpt(frames: &[LoggedFrame], around: std::ops::Range<usize>) -> String {
    let range = around.start.saturating_sub(12)..(around.end + 12).min(frames.len());
    frames[range.clone()]
        .iter()
        .zip(range)
        .map(|(f, i)| {
            let data: String = f.data.iter().map(|b| format!("{b:02X}")).collect();
            format!("\n  [{i}] ({:.6}) {:03X}#{data}", f.time_s, f.id)
        })
        .collect()
}

/// The i-th TPDO1 of a drive answers the i-th SYNC after its NMT start: a simulated drive
/// answers every SYNC once, in the order received, from the NMT start on, and the master
/// sends the NMT start and then the SYNCs. So the log, begun before the bring-up, pairs
/// every answer with its SYNC exactly, however late the drive's thread runs (a log begun
/// mid-run cannot: an answer to a SYNC from before its start looks like an extra TPDO). The
/// cell is stopped before the log ends, the driver (the SYNC producer) before the drives,
/// so every SYNC is answered.
fn check_answers(all: &[LoggedFrame], node: u8, servo_marker: usize) -> Answers {
    let decoded = |i: usize| all[i].frame();
    let start = (0..all.len())
        .rfind(|&i| {
            decoded(i)
                .and_then(|f| nmt::decode_command(&f))
                .is_some_and(|(command, target)| {
                    command == NmtCommand::Start && (target == node || target == 0)
                })
        })
        .unwrap_or_else(|| panic!("node {node}: no NMT start in the log"));
    assert!(
        start < servo_marker,
        "node {node}: NMT start while servoing"
    );
    let syncs: Vec<usize> = candump_log::syncs(all)
        .into_iter()
        .filter(|&i| i > start)
        .collect();
    let tpdos: Vec<usize> = (start..all.len())
        .filter(|&i| {
            decoded(i)
                .and_then(|f| Tpdo1::decode(&f))
                .is_some_and(|(n, _)| n == node)
        })
        .collect();
    let mut most_owed = 0;
    for (i, &tpdo) in tpdos.iter().enumerate() {
        let Some(&sync) = syncs.get(i) else {
            panic!(
                "node {node}: {} TPDO1 for {} SYNCs since its NMT start; TPDO {i} has no SYNC:{}",
                tpdos.len(),
                syncs.len(),
                excerpt(all, tpdo..tpdo + 1)
            );
        };
        assert!(
            tpdo > sync,
            "node {node}: TPDO {i} [{tpdo}] before its SYNC [{sync}]:{}",
            excerpt(all, tpdo..sync + 1)
        );
        most_owed = most_owed.max(syncs.partition_point(|&s| s < tpdo) - i);
    }
    assert_eq!(
        tpdos.len(),
        syncs.len(),
        "node {node}: {} TPDO1 for {} SYNCs since its NMT start; the first unanswered:{}",
        tpdos.len(),
        syncs.len(),
        excerpt(all, syncs.get(tpdos.len()).map_or(0..0, |&s| s..s + 1))
    );
    let sent = syncs.partition_point(|&s| s < servo_marker);
    let answered = tpdos.partition_point(|&t| t < servo_marker);
    Answers {
        syncs: syncs.len(),
        tpdos: tpdos.len(),
        most_owed,
        owed_at_servo_marker: sent - answered,
    }
}

/// Checks a run's log: the whole of it (from before the bring-up to after the cell
/// stopped) by [`check_answers`], the servo part (between the servo markers) as the
/// CANopen cycle of docs/joints.md: only SYNC, the drives' RPDO1/TPDO1 and heartbeats (no
/// EMCY, no SDO, no NMT); between two SYNCs exactly one RPDO1 per drive. Returns the servo
/// part split into cycles.
fn check_log(all: Vec<LoggedFrame>, nodes: &[u8], master_node: u8) -> BusLog {
    let servo_marker = candump_log::marker(&all, SERVO_MARKER).expect("the servo marker");
    let servo_end = candump_log::marker(&all, SERVO_END_MARKER).expect("the servo end marker");
    assert!(servo_marker < servo_end);
    let answers: BTreeMap<u8, Answers> = nodes
        .iter()
        .map(|&node| (node, check_answers(&all, node, servo_marker)))
        .collect();
    let frames = all[servo_marker..servo_end].to_vec();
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
            _ if MARKERS.iter().any(|&m| candump_log::is_marker(frame, m)) => {}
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
    BusLog {
        frames,
        syncs,
        cycles,
        answers,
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

/// The guest's cell: vcan0, the guest rate and stall tolerance, the release binaries, normal
/// scheduling (the guest's rates and time-outs follow its measured speed instead).
fn guest_setup<'a>(name: &'a str, binaries: &'a Path) -> CellSetup<'a> {
    CellSetup {
        bus: CellBus::SocketCan(BUS_A),
        rate_hz: Some(rate_hz()),
        stall_tolerance: Some(stall_tolerance()),
        bin_dir: Some(binaries),
        realtime: false,
        ..CellSetup::named(name)
    }
}

/// Brings the cell up on vcan0 with candump alongside (from before the bring-up to after
/// the cell stopped), runs `scenario` between the servo markers, and returns its result
/// with the checked log.
fn on_vcan<T>(
    name: &str,
    scenario: impl FnOnce(&Cell, &mut CandumpLog) -> T,
) -> Option<(T, BusLog, JointsConfig)> {
    if !require_can(BUS_A) {
        return None;
    }
    let _devices = exclusive_devices();
    let binaries = release_binaries();
    let log_path = std::env::temp_dir().join(format!("closed-loop-{name}.candump"));
    // A receive buffer that holds seconds of this bus (candump is descheduled at times), and
    // its drops reported (`-d`: the log checks need every frame).
    let mut candump = CandumpLog::start(BUS_A, &["-r", "4194304", "-d"], &log_path).unwrap();
    let cell = Cell::up(&guest_setup(name, &binaries)).unwrap();
    let joints = cell.settings().joints.clone();
    candump.mark(SERVO_MARKER).unwrap();
    let result = scenario(&cell, &mut candump);
    candump.mark(SERVO_END_MARKER).unwrap();
    assert!(!cell.has_ended(), "a process of the cell ended");
    cell.stop().unwrap();
    let frames = candump.finish().unwrap();
    println!("{name}: {} frames in {}", frames.len(), log_path.display());
    let nodes: Vec<u8> = joints.joints.iter().map(|j| j.node_id).collect();
    let log = check_log(frames, &nodes, joints.heartbeat.master_node_id);
    print_answers(name, &log);
    let _ = std::fs::remove_file(&log_path);
    Some((result, log, joints))
}

fn print_answers(what: &str, log: &BusLog) {
    let figures: Vec<String> = log
        .answers
        .iter()
        .map(|(node, a)| {
            format!(
                "node {node} {}/{} answered, at most {} owed, {} owed at the servo marker",
                a.tpdos, a.syncs, a.most_owed, a.owed_at_servo_marker
            )
        })
        .collect();
    println!("{what} answers since NMT start: {}", figures.join("; "));
}

/// The law `law` (`start --law`) converges on the start-up goal: by ground truth, with the
/// driver's states and the bus log checked.
fn converges_on_vcan(law: &str) {
    let started = Instant::now();
    let Some(((run, record), log, joints)) = on_vcan(&format!("vcan-{law}"), |cell, _| {
        let run = scenarios::servo_under(cell, law, converge_timeout())
            .unwrap_or_else(|error| panic!("{error}"));
        (run, cell.record().unwrap().clone())
    }) else {
        return;
    };
    check_driver_states(&record, run.started);
    print_pace(law, &record, run.started, 1.0 / rate_hz(), &log);
    let error = run.settled.final_error;
    println!(
        "{law} on vcan0 at {} Hz: settled within {:.1} mm / {:.1} mrad after {:.2} s ({} truths); \
         final true error {:.3} mm, {:.3} mrad; the test took {:.0} s",
        rate_hz(),
        CONVERGED.translation_cm * 10.0,
        CONVERGED.rotation_rad * 1e3,
        run.settled.after.as_secs_f64(),
        run.settled.truths,
        error.translation_cm * 10.0,
        error.rotation_rad * 1e3,
        started.elapsed().as_secs_f64()
    );
    check_approach(law, &log.targets(&joints, 0), &run.settled);
}

#[test]
fn pbvs_converges_on_vcan_with_candump() {
    converges_on_vcan("pbvs");
}

#[test]
fn ibvs_converges_on_vcan_with_candump() {
    converges_on_vcan("ibvs");
}

#[test]
fn hvs_converges_on_vcan_with_candump() {
    converges_on_vcan("hvs");
}

/// `scenarios::retarget_mid_run` (the default law): a retarget sent while the arm moves
/// towards the start-up goal, marked in the log, converges on the new goal by ground truth;
/// the RPDO targets from the cycle after the marker approach the joints it settles at.
#[test]
fn a_retarget_mid_run_converges_on_vcan_with_candump() {
    let started = Instant::now();
    let Some(((run, record), log, joints)) = on_vcan("vcan-retarget", |cell, candump| {
        let run = scenarios::retarget_mid_run(cell, converge_timeout(), || {
            candump.mark(RETARGET_MARKER).unwrap()
        })
        .unwrap_or_else(|error| panic!("{error}"));
        (run, cell.record().unwrap().clone())
    }) else {
        return;
    };
    check_driver_states(&record, run.started);
    print_pace("retarget", &record, run.started, 1.0 / rate_hz(), &log);
    assert!(
        !run.at_retarget.within(&CONVERGED),
        "already at the first goal: {:?}",
        run.at_retarget
    );
    println!(
        "retarget on vcan0 at {} Hz: sent {:.2} s after start ({:.2} cm, {:.3} rad from the first goal); \
         settled on the new goal {:.2} s after it ({} truths), final true error {:.3} mm, {:.3} mrad; \
         the test took {:.0} s",
        rate_hz(),
        run.retargeted.duration_since(run.started).as_secs_f64(),
        run.at_retarget.translation_cm,
        run.at_retarget.rotation_rad,
        run.settled.after.as_secs_f64(),
        run.settled.truths,
        run.settled.final_error.translation_cm * 10.0,
        run.settled.final_error.rotation_rad * 1e3,
        started.elapsed().as_secs_f64()
    );
    let marker = candump_log::marker(&log.frames, RETARGET_MARKER).expect("the retarget marker");
    // The first cycle closed by a SYNC after the marker: its RPDOs were sent after the
    // retarget was.
    let cycle = log.syncs[1..].partition_point(|&sync| sync < marker);
    check_approach(
        "after the retarget",
        &log.targets(&joints, cycle),
        &run.settled,
    );
}

/// `stop` while the arm moves fast, judged by cycles and events, not wall time: the
/// controller ends idle; no joint reverses (ground truth); the ramp takes no more set points
/// than the acceleration limit needs from the speed at the stop; the arm comes to rest and
/// stays there; and on the bus the RPDO targets from the stop marker on run to where they
/// end without passing it (no overshoot, no jump back).
#[test]
fn stop_brings_the_arm_to_rest_without_overshoot_on_vcan_with_candump() {
    let started = Instant::now();
    let period_s = 1.0 / rate_hz();
    let Some(((record, since, sent_ns, accepted_ns, accelerations), log, joints)) =
        on_vcan("vcan-stop", |cell, candump| {
            let accelerations = cell.settings().max_acceleration.clone();
            let since = Instant::now();
            cell.enable_and_start(&["start", "--law", "pbvs"], converge_timeout())
                .unwrap();
            // Fast: 0.1 rad/s at the shipped rate, slowed down like the whole motion.
            cell.wait_for_motion(since, 0.1 / cell.settings().time_scale, converge_timeout())
                .unwrap();
            candump.mark(STOP_MARKER).unwrap();
            let sent_ns = vservo_messages::monotonic_now_ns();
            cell.ctl(&["stop"]).unwrap();
            // Accepted: the controller's ramp has begun by now.
            let accepted_ns = vservo_messages::monotonic_now_ns();
            let deadline = Instant::now() + converge_timeout();
            while cell.controller_state().unwrap() != "idle" {
                assert!(Instant::now() < deadline, "the stop never ended in idle");
                std::thread::sleep(Duration::from_millis(200));
            }
            // Two seconds of cell time at rest.
            cell.wait_cycles((2.0 * rate_hz()) as usize, converge_timeout())
                .unwrap();
            let record = cell.record().unwrap().clone();
            (record, since, sent_ns, accepted_ns, accelerations)
        })
    else {
        return;
    };
    check_driver_states(&record, since);
    print_pace("stop", &record, since, period_s, &log);
    // Two counts per period is what a joint at rest jitters by.
    let noise = 2.0 * COUNT / period_s;
    let figures = stop_figures(record.truths_since(since), sent_ns, noise).unwrap();
    // The ramp: from the largest increment of the set points around the stop (the arm may
    // still accelerate until the controller has the command), each joint decelerates at its
    // limit, so the ramp has at most max |v_i|/(a_i·T) + 1 steps; counted in set points, so
    // a stall of the guest does not stretch it.
    let setpoints = record.setpoints_since(since);
    let commanded = commanded_speeds(setpoints, sent_ns, accepted_ns, period_s);
    let ramp_bound = commanded
        .iter()
        .zip(&accelerations)
        .map(|(v, a)| (v / (a * period_s)).ceil())
        .fold(0.0, f64::max) as usize
        + 1;
    let ramp_steps = setpoints
        .iter()
        .filter(|s| s.publish_time_ns > accepted_ns && s.increments.iter().any(|d| *d != 0.0))
        .count();
    // On the bus: from the first cycle closed after the marker to the end of the log.
    let marker = candump_log::marker(&log.frames, STOP_MARKER).expect("the stop marker");
    let cycle = log.syncs[1..].partition_point(|&sync| sync < marker);
    let targets = log.targets(&joints, cycle);
    let rest = targets.last().expect("RPDO targets after the stop").clone();
    let on_bus = approach(targets.iter().map(Vec::as_slice), &rest).unwrap();
    println!(
        "stop on vcan0 at {:.1} Hz: commanded up to {:.4} rad/s, actual {:.4} rad/s \
         (fastest joint); ramp {ramp_steps} set points (bound {ramp_bound}); at rest {:.1} s \
         of cell time after the command, observed {:.1} s; largest reversal {:.2e} rad/s \
         (noise {noise:.1e}); RPDO targets {:.4} rad from where they end at the marker, \
         largest move back {:.1e} rad over {} cycles; the test took {:.0} s",
        rate_hz(),
        commanded.iter().fold(0.0, |m: f64, v| m.max(*v)),
        speed(&figures.initial),
        figures.at_rest_after.map_or(f64::NAN, |d| d.as_secs_f64()),
        figures.observed.as_secs_f64(),
        figures.largest_reversal,
        on_bus.start,
        on_bus.largest_retreat,
        targets.len(),
        started.elapsed().as_secs_f64()
    );
    assert!(
        ramp_steps <= ramp_bound,
        "the ramp took {ramp_steps} set points, more than {ramp_bound}"
    );
    assert!(
        figures.largest_reversal <= noise,
        "overshoot: a joint reversed at {:.2e} rad/s",
        figures.largest_reversal
    );
    assert!(
        figures.at_rest_after.is_some(),
        "the arm was still moving at the end: {figures:?}"
    );
    assert!(
        on_bus.start > 10.0 * COUNT,
        "the arm hardly moved after the stop marker: {on_bus:?}"
    );
    assert!(
        on_bus.largest_retreat <= 2.0 * COUNT,
        "the RPDO targets passed where they end and came back: {on_bus:?}"
    );
}

/// `scenarios::kill_and_restart` of `victim` on vcan0, judged by cycles and events: the
/// joint driver holds and then stops exactly at its `[stream]` cycles after the last set
/// point it wrote; on the bus no RPDO target steps further in a cycle than the velocity
/// limit allows, and from the restart to the new `start` the targets do not change at all;
/// the truth agrees (no step beyond the limit, no motion while quiet); after `start` the
/// cell converges and the RPDO targets approach where it settles.
fn kill_on_vcan(victim: &str) {
    let started = Instant::now();
    // Two seconds of cell time after the restart.
    let quiet_cycles = (2.0 * rate_hz()) as usize;
    let Some(((run, record), log, joints)) =
        on_vcan(&format!("vcan-kill-{victim}"), |cell, candump| {
            let run = scenarios::kill_and_restart(
                cell,
                victim,
                quiet_cycles,
                converge_timeout(),
                |event| {
                    let marker = match event {
                        KillEvent::Kill => KILL_MARKER,
                        KillEvent::Restarted => RESTARTED_MARKER,
                        KillEvent::Start => RESUME_MARKER,
                    };
                    candump.mark(marker).unwrap()
                },
            )
            .unwrap_or_else(|error| panic!("{error}"));
            (run, cell.record().unwrap().clone())
        })
    else {
        return;
    };
    print_pace(victim, &record, run.killed, 1.0 / rate_hz(), &log);
    let cycle_of = |marker: u16| {
        let at = candump_log::marker(&log.frames, marker)
            .unwrap_or_else(|| panic!("marker {marker:03X} not in the log"));
        // The first cycle closed by a SYNC after the marker.
        log.syncs[1..].partition_point(|&sync| sync < at)
    };
    let (killed, restarted, resumed) = (
        cycle_of(KILL_MARKER),
        cycle_of(RESTARTED_MARKER),
        cycle_of(RESUME_MARKER),
    );
    let targets = log.targets(&joints, 0);
    let cycle_s = joints.cycle_s();
    let step_ratio = targets[killed.saturating_sub(1)..resumed]
        .windows(2)
        .flat_map(|pair| {
            joints.joints.iter().enumerate().map(move |(j, joint)| {
                ((pair[1][j] - pair[0][j]).abs() - COUNT).max(0.0) / (joint.max_velocity * cycle_s)
            })
        })
        .fold(0.0, f64::max);
    let quiet = &targets[restarted..resumed];
    let quiet_change = quiet
        .iter()
        .flat_map(|t| t.iter().zip(&quiet[0]).map(|(a, b)| (a - b).abs()))
        .fold(0.0, f64::max);
    let checked = run.check(quiet_cycles);
    println!(
        "kill {victim} on vcan0 at {:.1} Hz: {checked:?}; on the bus: largest RPDO step {step_ratio:.2} \
         × vmax·T from the kill to the new start, targets changed by {quiet_change:.1e} rad over \
         the {} cycles from the restart to it; truth: largest step {:.2} × vmax·T, motion before \
         start {:.1e} rad over {} truths; restarted as pid {}; converged {:.1} s after start; \
         the test took {:.0} s",
        rate_hz(),
        resumed - restarted,
        run.step_ratio,
        run.quiet_motion,
        run.quiet_truths,
        run.new_pid,
        run.settled.after.as_secs_f64(),
        started.elapsed().as_secs_f64()
    );
    if let Err(error) = checked {
        panic!("kill {victim}: {error}");
    }
    assert!(
        step_ratio <= 1.0,
        "an RPDO target stepped {step_ratio:.2} × vmax·T"
    );
    assert!(
        resumed - restarted >= quiet_cycles / 2,
        "only {} cycles on the bus from the restart to the new start",
        resumed - restarted
    );
    assert_eq!(quiet_change, 0.0, "the RPDO targets moved before start");
    check_approach(
        &format!("after the {victim} restart"),
        &log.targets(&joints, resumed),
        &run.settled,
    );
}

#[test]
fn killing_the_tracker_holds_stops_and_resumes_after_start_on_vcan_with_candump() {
    kill_on_vcan("tracker");
}

#[test]
fn killing_the_controller_holds_stops_and_resumes_after_start_on_vcan_with_candump() {
    kill_on_vcan("controller");
}

/// The log checks on made-up logs (no bus needed).
mod log_checks {
    use super::*;

    /// A log of `cycles` bus cycles of nodes 1 and 2 after their NMT start, the servo
    /// markers after `servo_at` cycles and before the last `tail` cycles: `answered(node,
    /// k)` says after which cycle's SYNC (≥ k) the drive answers SYNC k. The SYNCs of the
    /// last cycles are answered once the master has stopped.
    fn log(
        cycles: usize,
        servo_at: usize,
        tail: usize,
        answered: impl Fn(u8, usize) -> usize,
    ) -> Vec<LoggedFrame> {
        let mut frames = Vec::new();
        let mut push = |id: u32, data: &[u8]| {
            let time_s = frames.len() as f64 * 1e-3;
            frames.push(LoggedFrame {
                time_s,
                id,
                data: data.to_vec(),
            });
        };
        let pdo = [0x0f, 0, 0x10, 0, 0, 0];
        push(0x000, &[0x01, 0]);
        let mut owed: Vec<(u8, usize)> = Vec::new();
        for k in 0..cycles {
            if k == servo_at {
                push(u32::from(SERVO_MARKER), &[0x5a]);
            }
            if k == cycles - tail {
                push(u32::from(SERVO_END_MARKER), &[0x5a]);
            }
            for node in [1u8, 2] {
                push(0x200 + u32::from(node), &pdo);
            }
            push(0x080, &[]);
            owed.extend([(1, k), (2, k)]);
            owed.retain(|&(node, sync)| {
                let now = answered(node, sync).max(sync) <= k;
                if now {
                    push(0x180 + u32::from(node), &pdo);
                }
                !now
            });
        }
        for (node, _) in owed {
            push(0x180 + u32::from(node), &pdo);
        }
        frames
    }

    /// The count a log begun at the servo marker gave: node 2's TPDOs after the first SYNC
    /// of the servo part, and the SYNCs there.
    fn counted_from_the_servo_marker(frames: &[LoggedFrame], node: u32) -> (usize, usize) {
        let servo = candump_log::marker(frames, SERVO_MARKER).unwrap();
        let syncs = candump_log::syncs(&frames[servo..]);
        let tpdos = frames[servo + syncs[0]..]
            .iter()
            .filter(|f| f.id == 0x180 + node)
            .count();
        (tpdos, syncs.len())
    }

    #[test]
    fn a_drive_late_at_the_servo_marker_is_paired_exactly() {
        // Node 2 answers the SYNCs 17..=19 only after the SYNC of cycle 20, the servo part
        // beginning at cycle 20: three answers to SYNCs before it come after its first SYNC.
        let frames = log(60, 20, 5, |node, k| {
            if node == 2 && (17..20).contains(&k) {
                20
            } else {
                k
            }
        });
        // What the check of a log begun at the servo marker saw (`329 TPDO1 for 326 SYNCs`).
        let (tpdos, syncs) = counted_from_the_servo_marker(&frames, 2);
        assert_eq!(tpdos, syncs + 3);
        let log = check_log(frames, &[1, 2], 127);
        assert_eq!(
            log.answers[&2],
            Answers {
                syncs: 60,
                tpdos: 60,
                most_owed: 4,
                owed_at_servo_marker: 3,
            }
        );
        assert_eq!(log.answers[&1].most_owed, 1);
        assert_eq!(log.answers[&1].owed_at_servo_marker, 0);
    }

    #[test]
    #[should_panic(expected = "node 2: 61 TPDO1 for 60 SYNCs")]
    fn a_tpdo_without_a_sync_fails() {
        let mut frames = log(60, 20, 5, |_, k| k);
        let extra = frames.iter().rposition(|f| f.id == 0x182).unwrap();
        let copy = frames[extra].clone();
        frames.insert(extra, copy);
        check_log(frames, &[1, 2], 127);
    }

    #[test]
    #[should_panic(expected = "node 1: 59 TPDO1 for 60 SYNCs")]
    fn an_unanswered_sync_fails() {
        let mut frames = log(60, 20, 5, |_, k| k);
        let last = frames.iter().rposition(|f| f.id == 0x181).unwrap();
        frames.remove(last);
        check_log(frames, &[1, 2], 127);
    }
}
