//! Matches the streams per frame and counts what was lost. Every message carries the frame's
//! [`Stamp`], so a frame's times are collected under its sequence number whatever order the
//! bench happens to read the streams in; the CAN write of a frame is the `write_time_ns` of
//! the first joint state whose `applied` stamp is that frame's.

use std::collections::BTreeMap;

use vservo_messages::{
    FrameHeader, JointSetpoint, JointState, JointStreamState, SimTruth, Stamp, TrackedFeatures,
};

use crate::stats::Distribution;

/// The pipeline stages, in data-flow order; each ends with the publish (or CAN write) named.
pub const STAGE_NAMES: [&str; 4] = ["camera", "tracker", "controller", "CAN write"];

/// What the bench saw of one frame (CLOCK_MONOTONIC ns).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameTimes {
    pub capture_ns: u64,
    /// The frame itself was received (not only a message derived from it).
    pub frame_seen: bool,
    pub frame_publish_ns: Option<u64>,
    pub features_publish_ns: Option<u64>,
    pub setpoint_publish_ns: Option<u64>,
    pub can_write_ns: Option<u64>,
}

impl FrameTimes {
    /// Times at the end of each stage, in [`STAGE_NAMES`] order.
    fn stage_ends(&self) -> [Option<u64>; 4] {
        [
            self.frame_publish_ns,
            self.features_publish_ns,
            self.setpoint_publish_ns,
            self.can_write_ns,
        ]
    }
}

/// One stage over the run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageSummary {
    pub name: &'static str,
    /// Capture → end of this stage.
    pub from_capture: Distribution,
    /// End of the previous stage (capture for the camera) → end of this one.
    pub own: Distribution,
    /// This stage's part of the summed end-to-end latency over the frames that completed
    /// every stage (the shares add up to 1).
    pub share_of_end_to_end: f64,
}

/// Cycles lost, each where it was lost.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Losses {
    /// Frame sequence numbers in the window that nothing (frame, features, set point) carried.
    pub frames_skipped: u64,
    pub frames_without_features: u64,
    pub features_without_setpoint: u64,
    /// Set points whose stamp no joint state ever reported as applied (merged into the next
    /// one within one bus cycle, or dropped).
    pub setpoints_not_applied: u64,
    /// Increase of the joint driver's `bus.missed_cycles` over the window.
    pub driver_missed_cycles: u64,
    /// The part of `driver_missed_cycles` that were timer overruns (the rest: cycles in which
    /// a drive answered late); not counted again in the total.
    pub driver_overruns: u64,
    /// Joint states more than 1.5 periods apart (a bus cycle that published nothing).
    pub joint_state_gaps: u64,
    /// Gaps in the cell's truth sequence (the cell counts periods: a gap is a skipped deadline).
    pub cell_overruns: u64,
}

impl Losses {
    /// Every lost cycle, whichever stage lost it.
    pub fn total(&self) -> u64 {
        self.frames_skipped
            + self.frames_without_features
            + self.features_without_setpoint
            + self.setpoints_not_applied
            + self.driver_missed_cycles
            + self.joint_state_gaps
            + self.cell_overruns
    }
}

/// A frame whose set point never reached the bus, with what tells why: a set point
/// published within one bus cycle of the previous frame's was merged with the next by the
/// driver's burst merging (docs/joints.md, "Frame-synchronous cycle").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Unapplied {
    pub sequence: u64,
    /// Capture → the end of each stage it passed (camera, tracker, controller), ns.
    pub stage_ends_ns: [Option<u64>; 3],
    /// From the previous frame's set-point publish to this one's, ns.
    pub after_previous_setpoint_ns: Option<u64>,
    /// From this set point's publish to the next frame's, ns.
    pub before_next_setpoint_ns: Option<u64>,
}

/// The figures of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// Frames the window should hold (last − first sequence + 1).
    pub expected_frames: u64,
    /// Frames whose set point reached the bus (they have an end-to-end latency).
    pub completed_frames: u64,
    pub stages: [StageSummary; 4],
    pub losses: Losses,
    /// Gaps in the controller's set-point counter as the bench saw it: set points the bench's
    /// own subscription lost (diagnostic; not a pipeline loss).
    pub bench_missed_setpoints: u64,
    /// Bus cycles in which the joint driver had stopped the stream or a drive reported a
    /// fault (set points are ignored then: a cause of the losses above, not more of them).
    pub stopped_or_faulted_cycles: u64,
    /// Every frame counted in `losses.setpoints_not_applied`.
    pub unapplied: Vec<Unapplied>,
    /// Whether the losses coincide with rises of the VM's steal time (`None`: no samples).
    pub near_steal: Option<Coincidence>,
    /// Stalls of the whole VM in the window: every probe thread (one per CPU) late at once.
    pub vm_stalls: Vec<(u64, u64)>,
    /// Whether the losses coincide with those stalls (`None`: no probes ran).
    pub near_vm_stall: Option<Coincidence>,
    /// Stalls of any one CPU in the window: a probe thread late (its CPU did not run it).
    pub cpu_stalls: Vec<(u64, u64)>,
    /// Whether the losses coincide with those (`None`: no probes ran).
    pub near_cpu_stall: Option<Coincidence>,
    /// Every lost cycle, in time order.
    pub misses: Vec<Miss>,
    /// The SYNC period as a bus member of the bench receives the frames (its own scheduling
    /// included: an upper bound of the master's jitter); `None` when the bench saw no bus.
    pub sync: Option<SyncSummary>,
}

/// The bus's SYNC period in the window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyncSummary {
    pub cycle_ns: u64,
    pub period: Distribution,
    /// Intervals over 1.5 bus cycles (a late or lost SYNC) and whether they lie near a
    /// stall of one CPU (`None`: no probes ran): those not near one are the daemon's own.
    pub late: u64,
    pub late_near_cpu_stall: Option<Coincidence>,
}

/// One lost cycle: when, where, and the stall of one CPU nearest to it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Miss {
    /// When, from the window's start.
    pub into_window_ns: u64,
    pub what: &'static str,
    /// (how far from it, ns: 0 within it; its length, ns); `None` without stalls.
    pub nearest_cpu_stall: Option<(u64, u64)>,
}

/// The interval of `events` nearest to `t`: (distance, length).
fn nearest(t: u64, events: &[(u64, u64)]) -> Option<(u64, u64)> {
    events
        .iter()
        .map(|&(start, end)| {
            let distance = if t < start {
                start - t
            } else {
                t.saturating_sub(end)
            };
            (distance, end - start)
        })
        .min()
}

/// How many lost cycles lie within [`STALL_MARGIN_NS`] of some events, and how many would by
/// chance: the part of the window that margin around the events covers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coincidence {
    pub losses: u64,
    pub near: u64,
    pub by_chance: f64,
}

/// A loss this close to a stall counts as on it: a stall delays what follows by up to a few
/// cycles, and the steal counter moves in whole ticks (4–10 ms), read every millisecond or so
/// by the bench, which is itself stalled with the rest.
pub const STALL_MARGIN_NS: u64 = 30_000_000;

/// A probe thread later than this after its 1 ms sleep was stalled.
pub const PROBE_LATE_NS: u64 = 5_000_000;

/// `loss_times` against `events` (intervals, ns) within `[from_ns, to_ns)`.
fn coincidence(loss_times: &[u64], events: &[(u64, u64)], from_ns: u64, to_ns: u64) -> Coincidence {
    let near = |t: u64| {
        events
            .iter()
            .any(|&(start, end)| t + STALL_MARGIN_NS >= start && t <= end + STALL_MARGIN_NS)
    };
    // The part of the window within the margin of an event (in time order, merged).
    let mut sorted = events.to_vec();
    sorted.sort_unstable();
    let window = to_ns.min(u64::MAX / 2).saturating_sub(from_ns).max(1);
    let mut covered = 0;
    let mut end_of_last = from_ns;
    for (start, end) in sorted {
        let start = start
            .saturating_sub(STALL_MARGIN_NS)
            .max(end_of_last)
            .max(from_ns);
        let end = (end + STALL_MARGIN_NS).min(to_ns).max(start);
        covered += end - start;
        end_of_last = end_of_last.max(end);
    }
    Coincidence {
        losses: loss_times.len() as u64,
        near: loss_times.iter().filter(|&&t| near(t)).count() as u64,
        by_chance: covered as f64 / window as f64,
    }
}

/// The intervals in which every probe was stalled at once: the intersections of one gap per
/// probe (each probe's gaps in time order).
pub fn all_stalled(probes: &[Vec<(u64, u64)>]) -> Vec<(u64, u64)> {
    let Some((first, rest)) = probes.split_first() else {
        return Vec::new();
    };
    let mut common = first.clone();
    for gaps in rest {
        common = common
            .iter()
            .flat_map(|&(a0, a1)| {
                gaps.iter().filter_map(move |&(b0, b1)| {
                    let (start, end) = (a0.max(b0), a1.min(b1));
                    (end > start).then_some((start, end))
                })
            })
            .collect();
    }
    common
}

impl Summary {
    /// Capture → CAN write.
    pub fn end_to_end(&self) -> Distribution {
        self.stages[3].from_capture
    }
}

/// What the bench keeps of one joint state.
#[derive(Debug, Clone, Copy)]
struct StateTimes {
    sample_ns: u64,
    /// The driver's `bus.missed_cycles` and `bus.overruns` counters.
    missed: u64,
    overruns: u64,
    stopped_or_faulted: bool,
}

/// Collects the streams of one run; [`summarise`](Self::summarise) evaluates a window.
#[derive(Debug, Default)]
pub struct Recorder {
    frames: BTreeMap<u64, FrameTimes>,
    /// (setpoint_sequence, publish time) in arrival order.
    setpoint_counter: Vec<(u64, u64)>,
    joint_states: Vec<StateTimes>,
    /// (truth time, sequence).
    truths: Vec<(u64, u64)>,
    /// (time, the VM's steal counter in ticks), sampled by the bench.
    steal: Vec<(u64, u64)>,
    /// Per probe thread (one per CPU): the intervals it overslept its 1 ms sleep by more than
    /// [`PROBE_LATE_NS`].
    probes: Vec<Vec<(u64, u64)>>,
    /// First CAN-write time per applied frame whose set point the bench had not read yet
    /// (it reads the streams in turn: a joint state can come out before its set point).
    early_writes: BTreeMap<u64, u64>,
    /// SYNC receive times on the bus, and the bus cycle.
    syncs: Vec<u64>,
    bus_cycle_ns: u64,
}

impl Recorder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Room for `cycles` bus cycles of joint states, truths and set points.
    pub fn with_capacity(cycles: usize) -> Self {
        Self {
            frames: BTreeMap::new(),
            setpoint_counter: Vec::with_capacity(cycles),
            joint_states: Vec::with_capacity(cycles),
            truths: Vec::with_capacity(cycles),
            early_writes: BTreeMap::new(),
            steal: Vec::with_capacity(cycles),
            probes: Vec::new(),
            syncs: Vec::new(),
            bus_cycle_ns: 0,
        }
    }

    fn frame(&mut self, stamp: Stamp) -> &mut FrameTimes {
        self.frames
            .entry(stamp.sequence)
            .or_insert_with(|| FrameTimes {
                capture_ns: stamp.capture_time_ns,
                ..FrameTimes::default()
            })
    }

    pub fn on_frame(&mut self, header: &FrameHeader) {
        let frame = self.frame(header.stamp);
        frame.frame_seen = true;
        frame.frame_publish_ns = Some(header.publish_time_ns);
    }

    pub fn on_features(&mut self, features: &TrackedFeatures) {
        let frame = self.frame(features.stamp);
        frame
            .frame_publish_ns
            .get_or_insert(features.frame_publish_time_ns);
        frame.features_publish_ns = Some(features.publish_time_ns);
    }

    pub fn on_setpoint(&mut self, setpoint: &JointSetpoint) {
        let early_write = self.early_writes.remove(&setpoint.stamp.sequence);
        let frame = self.frame(setpoint.stamp);
        frame.setpoint_publish_ns = Some(setpoint.publish_time_ns);
        if let Some(write_ns) = early_write {
            frame.can_write_ns.get_or_insert(write_ns);
        }
        self.setpoint_counter
            .push((setpoint.setpoint_sequence, setpoint.publish_time_ns));
    }

    pub fn on_joint_state(&mut self, state: &JointState) {
        let stopped = state.stream_state == JointStreamState::Stopped as u32
            || state.fault_bits.iter().any(|&bits| bits != 0);
        self.joint_states.push(StateTimes {
            sample_ns: state.sample_time_ns,
            missed: state.bus.missed_cycles,
            overruns: state.bus.overruns,
            stopped_or_faulted: stopped,
        });
        if state.applied == Stamp::default() {
            return;
        }
        // The first joint state that reports a frame's set point applied is its CAN write (the
        // driver keeps reporting the last one); kept aside until the set point is read.
        match self.frames.get_mut(&state.applied.sequence) {
            Some(frame) if frame.setpoint_publish_ns.is_some() => {
                frame.can_write_ns.get_or_insert(state.write_time_ns);
            }
            _ => {
                self.early_writes
                    .entry(state.applied.sequence)
                    .or_insert(state.write_time_ns);
            }
        }
    }

    pub fn on_truth(&mut self, truth: &SimTruth) {
        self.truths.push((truth.time_ns, truth.sequence));
    }

    /// The late wake-ups of one probe thread over the run: (slept at, woke at), ns.
    pub fn on_probe(&mut self, gaps: Vec<(u64, u64)>) {
        self.probes.push(gaps);
    }

    /// The VM's steal counter (`cpu::read_steal`) read at `time_ns`.
    /// The SYNC receive times a bus member saw, and the bus cycle they should be apart.
    pub fn on_syncs(&mut self, times: Vec<u64>, bus_cycle_ns: u64) {
        self.syncs = times;
        self.bus_cycle_ns = bus_cycle_ns;
    }

    pub fn on_steal(&mut self, time_ns: u64, ticks: u64) {
        self.steal.push((time_ns, ticks));
    }

    /// Capture time of the first frame a set point was seen for, captured at `not_before_ns`
    /// or later: where servoing began.
    pub fn first_setpoint_capture_ns(&self, not_before_ns: u64) -> Option<u64> {
        self.frames
            .values()
            .find(|f| f.setpoint_publish_ns.is_some() && f.capture_ns >= not_before_ns)
            .map(|f| f.capture_ns)
    }

    /// The figures of the frames captured in `[from_ns, to_ns)`; joint states and truths by
    /// their own times in the same window. `period_ns` is the bus cycle.
    pub fn summarise(&self, from_ns: u64, to_ns: u64, period_ns: u64) -> Summary {
        let in_window = |t: u64| (from_ns..to_ns).contains(&t);
        let frames: Vec<(u64, &FrameTimes)> = self
            .frames
            .iter()
            .filter(|(_, f)| in_window(f.capture_ns))
            .map(|(&sequence, f)| (sequence, f))
            .collect();
        let mut losses = Losses::default();
        // When each lost cycle was lost, and where.
        let mut lost: Vec<(u64, &'static str)> = Vec::new();
        let expected_frames = match (frames.first(), frames.last()) {
            (Some((first, _)), Some((last, _))) => last - first + 1,
            _ => 0,
        };
        losses.frames_skipped = expected_frames - frames.len() as u64;
        for pair in frames.windows(2) {
            let skipped = pair[1].0 - pair[0].0 - 1;
            lost.extend(std::iter::repeat_n(
                (pair[1].1.capture_ns, "frame skipped"),
                skipped as usize,
            ));
        }

        let mut from_capture: [Vec<u64>; 4] = Default::default();
        let mut own: [Vec<u64>; 4] = Default::default();
        let mut own_sums = [0u128; 4];
        let mut completed_frames = 0;
        let mut unapplied = Vec::new();
        for (index, (sequence, frame)) in frames.iter().enumerate() {
            let ends = frame.stage_ends();
            if frame.features_publish_ns.is_none() {
                losses.frames_without_features += 1;
                lost.push((frame.capture_ns, "no features"));
            } else if frame.setpoint_publish_ns.is_none() {
                losses.features_without_setpoint += 1;
                lost.push((frame.capture_ns, "no set point"));
            } else if frame.can_write_ns.is_none() {
                losses.setpoints_not_applied += 1;
                lost.push((frame.capture_ns, "set point merged"));
                let setpoint_ns = frame.setpoint_publish_ns;
                let neighbour = |at: Option<usize>| {
                    at.and_then(|i| frames.get(i))
                        .and_then(|(_, f)| f.setpoint_publish_ns)
                };
                let since = |a: Option<u64>, b: Option<u64>| Some(b?.saturating_sub(a?));
                unapplied.push(Unapplied {
                    sequence: *sequence,
                    stage_ends_ns: [0, 1, 2]
                        .map(|stage| ends[stage].map(|end| end.saturating_sub(frame.capture_ns))),
                    after_previous_setpoint_ns: since(neighbour(index.checked_sub(1)), setpoint_ns),
                    before_next_setpoint_ns: since(setpoint_ns, neighbour(Some(index + 1))),
                });
            }
            let mut previous = Some(frame.capture_ns);
            for (stage, end) in ends.iter().enumerate() {
                if let Some(end) = *end {
                    from_capture[stage].push(end.saturating_sub(frame.capture_ns));
                    if let Some(start) = previous {
                        own[stage].push(end.saturating_sub(start));
                    }
                }
                previous = *end;
            }
            if ends.iter().all(Option::is_some) {
                completed_frames += 1;
                let mut previous = frame.capture_ns;
                for (stage, end) in ends.iter().flatten().enumerate() {
                    own_sums[stage] += u128::from(end.saturating_sub(previous));
                    previous = *end;
                }
            }
        }
        let total: u128 = own_sums.iter().sum();
        let stages = std::array::from_fn(|stage| StageSummary {
            name: STAGE_NAMES[stage],
            from_capture: Distribution::of(&mut from_capture[stage]),
            own: Distribution::of(&mut own[stage]),
            share_of_end_to_end: if total == 0 {
                0.0
            } else {
                own_sums[stage] as f64 / total as f64
            },
        });

        let states: Vec<&StateTimes> = self
            .joint_states
            .iter()
            .filter(|s| in_window(s.sample_ns))
            .collect();
        let stopped_or_faulted_cycles = states.iter().filter(|s| s.stopped_or_faulted).count();
        if let (Some(first), Some(last)) = (states.first(), states.last()) {
            losses.driver_missed_cycles = last.missed.saturating_sub(first.missed);
            losses.driver_overruns = last.overruns.saturating_sub(first.overruns);
        }
        for pair in states.windows(2) {
            let overruns = pair[1].overruns.saturating_sub(pair[0].overruns);
            let missed = pair[1].missed.saturating_sub(pair[0].missed);
            lost.extend(std::iter::repeat_n(
                (pair[1].sample_ns, "bus timer overrun"),
                overruns.min(missed) as usize,
            ));
            lost.extend(std::iter::repeat_n(
                (pair[1].sample_ns, "drive answered late"),
                missed.saturating_sub(overruns) as usize,
            ));
            if pair[1].sample_ns.saturating_sub(pair[0].sample_ns) * 2 > period_ns * 3 {
                losses.joint_state_gaps += 1;
                lost.push((pair[1].sample_ns, "joint state gap"));
            }
        }
        let truths: Vec<&(u64, u64)> = self.truths.iter().filter(|(t, _)| in_window(*t)).collect();
        // As `sequence_gaps` counts them (a repeat or step back skips nothing), with their times.
        let mut newest: Option<u64> = None;
        for &&(time_ns, sequence) in &truths {
            let skipped = newest.map_or(0, |n| sequence.saturating_sub(n + 1));
            losses.cell_overruns += skipped;
            lost.extend(std::iter::repeat_n(
                (time_ns, "cell overrun"),
                skipped as usize,
            ));
            newest = Some(newest.map_or(sequence, |n| n.max(sequence)));
        }
        lost.sort_unstable();
        let loss_times: Vec<u64> = lost.iter().map(|(t, _)| *t).collect();
        let near_steal = (self.steal.len() >= 2).then(|| {
            // The first reading after each rise of the counter.
            let rises: Vec<(u64, u64)> = self
                .steal
                .windows(2)
                .filter(|pair| pair[1].1 > pair[0].1)
                .map(|pair| (pair[1].0, pair[1].0))
                .collect();
            coincidence(&loss_times, &rises, from_ns, to_ns)
        });
        let vm_stalls: Vec<(u64, u64)> = all_stalled(&self.probes)
            .into_iter()
            .filter(|&(start, end)| end > from_ns && start < to_ns)
            .collect();
        let near_vm_stall =
            (!self.probes.is_empty()).then(|| coincidence(&loss_times, &vm_stalls, from_ns, to_ns));
        let mut cpu_stalls: Vec<(u64, u64)> = self
            .probes
            .iter()
            .flatten()
            .copied()
            .filter(|&(start, end)| end > from_ns && start < to_ns)
            .collect();
        cpu_stalls.sort_unstable();
        let near_cpu_stall = (!self.probes.is_empty())
            .then(|| coincidence(&loss_times, &cpu_stalls, from_ns, to_ns));
        let sync = (self.bus_cycle_ns > 0).then(|| {
            let syncs: Vec<u64> = self
                .syncs
                .iter()
                .copied()
                .filter(|t| in_window(*t))
                .collect();
            let mut periods: Vec<u64> = syncs.windows(2).map(|w| w[1] - w[0]).collect();
            let late: Vec<u64> = syncs
                .windows(2)
                .filter(|w| (w[1] - w[0]) * 2 > self.bus_cycle_ns * 3)
                .map(|w| w[1])
                .collect();
            SyncSummary {
                cycle_ns: self.bus_cycle_ns,
                period: Distribution::of(&mut periods),
                late: late.len() as u64,
                late_near_cpu_stall: (!self.probes.is_empty())
                    .then(|| coincidence(&late, &cpu_stalls, from_ns, to_ns)),
            }
        });
        let misses = lost
            .iter()
            .map(|&(time_ns, what)| Miss {
                into_window_ns: time_ns.saturating_sub(from_ns),
                what,
                nearest_cpu_stall: nearest(time_ns, &cpu_stalls),
            })
            .collect();
        let bench_missed_setpoints = sequence_gaps(
            self.setpoint_counter
                .iter()
                .filter(|(t, _)| in_window(*t))
                .map(|(sequence, _)| *sequence),
        );
        Summary {
            expected_frames,
            completed_frames,
            stages,
            losses,
            bench_missed_setpoints,
            stopped_or_faulted_cycles: stopped_or_faulted_cycles as u64,
            unapplied,
            near_steal,
            vm_stalls,
            near_vm_stall,
            cpu_stalls,
            near_cpu_stall,
            misses,
            sync,
        }
    }
}

/// Numbers skipped in an increasing sequence (a repeat or step back counts nothing).
fn sequence_gaps(sequence: impl Iterator<Item = u64>) -> u64 {
    let mut gaps = 0;
    let mut previous: Option<u64> = None;
    for value in sequence {
        if let Some(previous) = previous
            && value > previous + 1
        {
            gaps += value - previous - 1;
        }
        previous = Some(previous.map_or(value, |p| p.max(value)));
    }
    gaps
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const PERIOD: u64 = 10 * MS;

    fn stamp(sequence: u64) -> Stamp {
        Stamp {
            sequence,
            capture_time_ns: sequence * PERIOD,
        }
    }

    /// Frame `sequence` through every stage: camera 1 ms, tracker +2 ms, controller +1 ms,
    /// CAN write `write_after_ms` after the capture.
    fn full_cycle(recorder: &mut Recorder, sequence: u64, write_after_ms: u64) {
        let capture = sequence * PERIOD;
        recorder.on_frame(&FrameHeader {
            stamp: stamp(sequence),
            publish_time_ns: capture + MS,
            ..FrameHeader::default()
        });
        recorder.on_features(&TrackedFeatures {
            stamp: stamp(sequence),
            frame_publish_time_ns: capture + MS,
            publish_time_ns: capture + 3 * MS,
            ..TrackedFeatures::default()
        });
        recorder.on_setpoint(&JointSetpoint {
            stamp: stamp(sequence),
            setpoint_sequence: sequence,
            publish_time_ns: capture + 4 * MS,
            ..JointSetpoint::default()
        });
        recorder.on_joint_state(&JointState {
            applied: stamp(sequence),
            sample_time_ns: capture + write_after_ms * MS,
            write_time_ns: capture + write_after_ms * MS,
            ..JointState::default()
        });
    }

    #[test]
    fn latencies_per_stage_are_measured_from_the_frames_own_capture() {
        let mut recorder = Recorder::new();
        for sequence in 1..=100 {
            full_cycle(&mut recorder, sequence, 5);
        }
        let summary = recorder.summarise(0, 1000 * PERIOD, PERIOD);
        assert_eq!(summary.expected_frames, 100);
        assert_eq!(summary.completed_frames, 100);
        assert_eq!(summary.losses, Losses::default());
        let from_capture: Vec<u64> = summary
            .stages
            .iter()
            .map(|s| s.from_capture.p50_ns)
            .collect();
        assert_eq!(from_capture, [MS, 3 * MS, 4 * MS, 5 * MS]);
        let own: Vec<u64> = summary.stages.iter().map(|s| s.own.max_ns).collect();
        assert_eq!(own, [MS, 2 * MS, MS, MS]);
        let shares: Vec<f64> = summary
            .stages
            .iter()
            .map(|s| s.share_of_end_to_end)
            .collect();
        assert_eq!(shares, [0.2, 0.4, 0.2, 0.2]);
        assert_eq!(summary.end_to_end().samples, 100);
    }

    #[test]
    fn each_loss_is_counted_where_it_happened() {
        let mut recorder = Recorder::new();
        for sequence in 1..=10 {
            match sequence {
                // Never published by anyone: a skipped frame.
                3 => {}
                // The tracker published nothing for it.
                5 => recorder.on_frame(&FrameHeader {
                    stamp: stamp(5),
                    publish_time_ns: 5 * PERIOD + MS,
                    ..FrameHeader::default()
                }),
                // A set point merged into the next before the bus cycle: never reported as applied.
                7 => {
                    full_cycle(&mut recorder, 7, 5);
                    recorder.frames.get_mut(&7).unwrap().can_write_ns = None;
                }
                _ => full_cycle(&mut recorder, sequence, 5),
            }
        }
        let summary = recorder.summarise(0, 1000 * PERIOD, PERIOD);
        assert_eq!(summary.expected_frames, 10);
        assert_eq!(summary.completed_frames, 7);
        assert_eq!(summary.losses.frames_skipped, 1);
        assert_eq!(summary.losses.frames_without_features, 1);
        assert_eq!(summary.losses.setpoints_not_applied, 1);
        // What tells why: its stage times and its set point's spacing from its neighbours'.
        assert_eq!(
            summary.unapplied,
            [Unapplied {
                sequence: 7,
                stage_ends_ns: [Some(MS), Some(3 * MS), Some(4 * MS)],
                after_previous_setpoint_ns: Some(PERIOD),
                before_next_setpoint_ns: Some(PERIOD),
            }]
        );
        // Joint states of frames 2 → 4 and 4 → 6 are two periods apart.
        assert_eq!(summary.losses.joint_state_gaps, 2);
        assert_eq!(summary.losses.total(), 5);
        // The counter skipped 3 and 5 (never sent), seen as set points the bench missed.
        assert_eq!(summary.bench_missed_setpoints, 2);
    }

    #[test]
    fn a_joint_state_read_before_its_set_point_still_counts_as_the_can_write() {
        let mut recorder = Recorder::new();
        let capture = 7 * PERIOD;
        recorder.on_frame(&FrameHeader {
            stamp: stamp(7),
            publish_time_ns: capture + MS,
            ..FrameHeader::default()
        });
        recorder.on_features(&TrackedFeatures {
            stamp: stamp(7),
            frame_publish_time_ns: capture + MS,
            publish_time_ns: capture + 2 * MS,
            ..TrackedFeatures::default()
        });
        // The bench happened to read the joint state first.
        recorder.on_joint_state(&JointState {
            applied: stamp(7),
            sample_time_ns: capture + 4 * MS,
            write_time_ns: capture + 4 * MS,
            ..JointState::default()
        });
        recorder.on_setpoint(&JointSetpoint {
            stamp: stamp(7),
            setpoint_sequence: 7,
            publish_time_ns: capture + 3 * MS,
            ..JointSetpoint::default()
        });
        let summary = recorder.summarise(0, 1000 * PERIOD, PERIOD);
        assert_eq!(summary.losses.setpoints_not_applied, 0);
        assert_eq!(summary.end_to_end().p50_ns, 4 * MS);
    }

    #[test]
    fn the_can_write_is_the_first_cycle_that_applied_the_set_point() {
        let mut recorder = Recorder::new();
        full_cycle(&mut recorder, 1, 11);
        // The next cycle still reports the same set point, written again later.
        recorder.on_joint_state(&JointState {
            applied: stamp(1),
            sample_time_ns: PERIOD + 21 * MS,
            write_time_ns: PERIOD + 21 * MS,
            ..JointState::default()
        });
        let summary = recorder.summarise(0, 10 * PERIOD, PERIOD);
        assert_eq!(summary.end_to_end().max_ns, 11 * MS);
    }

    /// 20 cycles of joint states and truths: driver misses at cycles 5, 10 and 15, the cell's
    /// deadlines 12 and 13 skipped; `each_cycle` adds more per cycle.
    fn misses_and_overruns(mut each_cycle: impl FnMut(&mut Recorder, u64)) -> Recorder {
        let mut recorder = Recorder::new();
        for cycle in 0..20u64 {
            recorder.on_joint_state(&JointState {
                sample_time_ns: cycle * PERIOD,
                bus: vservo_messages::BusStatistics {
                    missed_cycles: cycle / 5,
                    ..Default::default()
                },
                ..JointState::default()
            });
            let sequence = if cycle >= 12 { cycle + 2 } else { cycle };
            recorder.on_truth(&SimTruth {
                sequence,
                time_ns: cycle * PERIOD,
                ..SimTruth::default()
            });
            each_cycle(&mut recorder, cycle);
        }
        recorder
    }

    #[test]
    fn driver_counters_and_cell_overruns_count_within_the_window_only() {
        let mut recorder = misses_and_overruns(|_, _| {});
        recorder.on_joint_state(&JointState {
            sample_time_ns: 20 * PERIOD,
            stream_state: JointStreamState::Stopped as u32,
            bus: vservo_messages::BusStatistics {
                missed_cycles: 3,
                ..Default::default()
            },
            ..JointState::default()
        });
        let whole = recorder.summarise(0, 21 * PERIOD, PERIOD);
        assert_eq!(whole.stopped_or_faulted_cycles, 1);
        assert_eq!(whole.losses.driver_missed_cycles, 3);
        assert_eq!(whole.losses.cell_overruns, 2);
        let early = recorder.summarise(0, 10 * PERIOD, PERIOD);
        assert_eq!(early.stopped_or_faulted_cycles, 0);
        assert_eq!(early.losses.driver_missed_cycles, 1);
        assert_eq!(early.losses.cell_overruns, 0);
    }

    #[test]
    fn losses_are_matched_to_the_rises_of_the_steal_time() {
        // One stolen tick, first seen at 118 ms.
        let mut recorder = misses_and_overruns(|recorder, cycle| {
            recorder.on_steal(cycle * PERIOD + 8 * MS, if cycle >= 11 { 1 } else { 0 });
        });
        // Two probes late together from 153 to 160 ms (one 150..160, the other 153..170),
        // each alone elsewhere.
        recorder.on_probe(vec![(20 * MS, 27 * MS), (150 * MS, 160 * MS)]);
        recorder.on_probe(vec![(153 * MS, 170 * MS), (190 * MS, 196 * MS)]);
        let summary = recorder.summarise(0, 20 * PERIOD, PERIOD);
        // Within 30 ms of 118 ms: the miss at 100 ms and both overruns (120 ms), not 50 or
        // 150 ms; the margin covers 88..148 ms of the 200 ms window.
        let steal = summary.near_steal.unwrap();
        assert_eq!(steal.losses, 5);
        assert_eq!(steal.near, 3);
        assert!((steal.by_chance - 0.3).abs() < 1e-12, "{steal:?}");
        // The common stall 153..160 ms: within 30 ms only the miss at 150 ms (the overruns at
        // 120 ms are 33 ms before it); the margin covers 123..190 ms.
        assert_eq!(summary.vm_stalls, vec![(153 * MS, 160 * MS)]);
        let vm = summary.near_vm_stall.unwrap();
        assert_eq!(vm.near, 1);
        assert!((vm.by_chance - 67.0 / 200.0).abs() < 1e-12, "{vm:?}");
        // Any one probe late: 20..27, 150..160, 153..170, 190..196 ms, in time order. Within
        // 30 ms: the misses at 50 and 150 ms and the overruns at 120 ms; the margin covers
        // 0..57 and 120..200 ms.
        assert_eq!(summary.cpu_stalls.len(), 4);
        assert_eq!(summary.cpu_stalls[0], (20 * MS, 27 * MS));
        let cpu = summary.near_cpu_stall.unwrap();
        assert_eq!(cpu.near, 4, "{cpu:?}");
        assert!((cpu.by_chance - 137.0 / 200.0).abs() < 1e-12, "{cpu:?}");
        // Each miss, in time order, with the nearest of those stalls.
        let misses: Vec<_> = summary
            .misses
            .iter()
            .map(|m| (m.into_window_ns / MS, m.what, m.nearest_cpu_stall))
            .collect();
        assert_eq!(
            misses,
            vec![
                (50, "drive answered late", Some((23 * MS, 7 * MS))),
                (100, "drive answered late", Some((50 * MS, 10 * MS))),
                (120, "cell overrun", Some((30 * MS, 10 * MS))),
                (120, "cell overrun", Some((30 * MS, 10 * MS))),
                (150, "drive answered late", Some((0, 10 * MS))),
            ]
        );
        assert!(
            Recorder::new()
                .summarise(0, PERIOD, PERIOD)
                .near_steal
                .is_none()
        );
    }

    #[test]
    fn sequence_gaps_ignore_repeats() {
        assert_eq!(sequence_gaps([1, 2, 2, 5, 6].into_iter()), 2);
        assert_eq!(sequence_gaps(std::iter::empty()), 0);
    }

    #[test]
    fn sync_periods_and_late_syncs_near_stalls_are_counted() {
        let cycle = 5_000_000;
        let mut recorder = Recorder::new();
        // Every 5 ms, one SYNC 12 ms late at 50 ms (a probe stall around it), one 9 ms late
        // at 100 ms (no stall near).
        let mut times: Vec<u64> = (0..40).map(|k| k * cycle).collect();
        times.retain(|&t| t != 45_000_000 && t != 95_000_000);
        recorder.on_syncs(times, cycle);
        recorder.on_probe(vec![(40_000_000, 49_000_000)]);
        let summary = recorder.summarise(0, 200 * cycle, PERIOD);
        let sync = summary.sync.expect("syncs were recorded");
        assert_eq!(sync.period.p50_ns, cycle);
        assert_eq!(sync.period.max_ns, 2 * cycle);
        assert_eq!(sync.late, 2);
        let near = sync.late_near_cpu_stall.unwrap();
        assert_eq!((near.losses, near.near), (2, 1));
    }
}
