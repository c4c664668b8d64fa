//! The bench's tables, as markdown (printed as they are and written to a file that
//! docs/benchmarks.md quotes).

use std::fmt::Write;

use crate::record::{Coincidence, Summary};

/// The targets.
pub const END_TO_END_P99_TARGET_NS: u64 = 1_000_000;

/// CPU use of one process over the recorded window.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcessCpu {
    pub name: String,
    /// % of one core.
    pub percent: f64,
    /// Threads under SCHED_FIFO at the end of the run.
    pub fifo_threads: usize,
}

/// One configuration's run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunReport {
    /// E.g. "normal scheduling" or "SCHED_FIFO".
    pub label: String,
    pub seconds: f64,
    pub summary: Summary,
    pub cpu: Vec<ProcessCpu>,
    pub retargets_accepted: u32,
    pub retargets_refused: u32,
    /// The controller's state at the end, and the reason of its last transition.
    pub final_state: String,
    /// CPU time the hypervisor stole from this VM over the window (all CPUs), ms; `None`
    /// where `/proc/stat` has no steal figure.
    pub stolen_ms: Option<f64>,
    /// Whether every probe thread ran SCHED_FIFO (see [`crate::record::PROBE_LATE_NS`]).
    pub probes_realtime: bool,
}

impl RunReport {
    pub fn latency_target_met(&self) -> bool {
        let e2e = self.summary.end_to_end();
        e2e.samples > 0 && e2e.p99_ns <= END_TO_END_P99_TARGET_NS
    }

    pub fn cycle_target_met(&self) -> bool {
        self.summary.completed_frames > 0 && self.summary.losses.total() == 0
    }

    pub fn total_cpu_percent(&self) -> f64 {
        self.cpu.iter().map(|p| p.percent).sum()
    }
}

fn ms(ns: u64) -> String {
    format!("{:.3}", ns as f64 / 1e6)
}

fn verdict(met: bool) -> &'static str {
    if met { "**met**" } else { "**not met**" }
}

/// The tables of one run.
pub fn markdown(run: &RunReport) -> String {
    let s = &run.summary;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "#### {}: {:.0} s, {} frames expected, {} reached the bus\n",
        run.label, run.seconds, s.expected_frames, s.completed_frames
    );
    let _ = writeln!(
        out,
        "| stage | capture → end p50 (ms) | p99 | max | stage alone p50 (ms) | p99 | max | share of end to end |"
    );
    let _ = writeln!(out, "|---|---:|---:|---:|---:|---:|---:|---:|");
    for stage in &s.stages {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {:.1} % |",
            stage.name,
            ms(stage.from_capture.p50_ns),
            ms(stage.from_capture.p99_ns),
            ms(stage.from_capture.max_ns),
            ms(stage.own.p50_ns),
            ms(stage.own.p99_ns),
            ms(stage.own.max_ns),
            100.0 * stage.share_of_end_to_end
        );
    }
    let e2e = s.end_to_end();
    let _ = writeln!(
        out,
        "| **end to end** (capture → CAN write) | **{}** | **{}** | **{}** | | | | 100 % |\n",
        ms(e2e.p50_ns),
        ms(e2e.p99_ns),
        ms(e2e.max_ns)
    );
    let l = &s.losses;
    let _ = writeln!(out, "| missed cycles | count |");
    let _ = writeln!(out, "|---|---:|");
    let driver_late = l.driver_missed_cycles.saturating_sub(l.driver_overruns);
    for (what, count) in [
        (
            "frames skipped (sequence gaps)",
            l.frames_skipped.to_string(),
        ),
        (
            "frames the tracker published nothing for",
            l.frames_without_features.to_string(),
        ),
        (
            "features the controller published no set point for",
            l.features_without_setpoint.to_string(),
        ),
        (
            "set points never applied (no joint state with their stamp)",
            l.setpoints_not_applied.to_string(),
        ),
        (
            "joint driver `missed_cycles` (timer overruns + cycles a drive answered late)",
            format!(
                "{} ({} + {driver_late})",
                l.driver_missed_cycles, l.driver_overruns
            ),
        ),
        (
            "bus cycles without a joint state (> 1.5 periods apart)",
            l.joint_state_gaps.to_string(),
        ),
        (
            "cell overruns (truth sequence gaps)",
            l.cell_overruns.to_string(),
        ),
    ] {
        let _ = writeln!(out, "| {what} | {count} |");
    }
    let _ = writeln!(out, "| **total** | **{}** |", l.total());
    let _ = writeln!(
        out,
        "| bus cycles with the set-point stream stopped or a drive fault (a cause, not counted again) | {} |\n",
        s.stopped_or_faulted_cycles
    );
    if !s.unapplied.is_empty() {
        let _ = writeln!(
            out,
            "| set point never applied: frame | capture → camera / tracker / controller (ms) | after the previous set point (ms) | before the next (ms) |"
        );
        let _ = writeln!(out, "|---:|---|---:|---:|");
        let opt = |ns: Option<u64>| ns.map_or("–".to_owned(), ms);
        for u in &s.unapplied {
            let ends = u.stage_ends_ns.map(opt).join(" / ");
            let _ = writeln!(
                out,
                "| {} | {ends} | {} | {} |",
                u.sequence,
                opt(u.after_previous_setpoint_ns),
                opt(u.before_next_setpoint_ns)
            );
        }
        let _ = writeln!(out);
    }
    let _ = writeln!(
        out,
        "| process | CPU (% of one core) | SCHED_FIFO threads |"
    );
    let _ = writeln!(out, "|---|---:|---:|");
    for process in &run.cpu {
        let _ = writeln!(
            out,
            "| {} | {:.1} | {} |",
            process.name, process.percent, process.fifo_threads
        );
    }
    let _ = writeln!(out, "| **all** | **{:.1}** | |\n", run.total_cpu_percent());
    if let Some(stolen) = run.stolen_ms {
        let _ = writeln!(
            out,
            "The hypervisor stole {stolen:.0} ms of CPU from this VM over the window \
             (steal time, `/proc/stat`).\n"
        );
    }
    let late_ms = crate::record::PROBE_LATE_NS / 1_000_000;
    if let Some(vm) = s.near_vm_stall {
        stall_line(
            &mut out,
            &format!(
                "Stalls of the whole VM (one probe thread per CPU sleeping 1 ms, all of them \
                 more than {late_ms} ms late at once)"
            ),
            &s.vm_stalls,
            vm,
        );
    }
    if let Some(cpu) = s.near_cpu_stall {
        stall_line(
            &mut out,
            &format!(
                "Stalls of one CPU (its probe more than {late_ms} ms late{})",
                if run.probes_realtime {
                    "; the probes run SCHED_FIFO 99, so only a CPU that did not run delays one"
                } else {
                    "; the probes run at normal scheduling, so a busy CPU can delay one too"
                }
            ),
            &s.cpu_stalls,
            cpu,
        );
    }
    if s.near_cpu_stall.is_some() && !s.misses.is_empty() {
        out.push_str(
            "| missed cycle at (s into the window) | where | nearest stall of one CPU: how far (ms) | its length (ms) |\n\
             |---:|---|---:|---:|\n",
        );
        for miss in &s.misses {
            let (far, length) = miss
                .nearest_cpu_stall
                .map_or(("–".to_owned(), "–".to_owned()), |(far, length)| {
                    (ms(far), ms(length))
                });
            let _ = writeln!(
                out,
                "| {:.3} | {} | {far} | {length} |",
                miss.into_window_ns as f64 * 1e-9,
                miss.what
            );
        }
        out.push('\n');
    }
    if let Some(steal) = s.near_steal
        && steal.losses > 0
    {
        let _ = writeln!(
            out,
            "Of the {} missed cycles, {} lie within {} ms of a rise of the steal time; by \
             chance alone {:.1} % of them would.\n",
            steal.losses,
            steal.near,
            crate::record::STALL_MARGIN_NS / 1_000_000,
            100.0 * steal.by_chance
        );
    }
    if let Some(sync) = &s.sync {
        let _ = writeln!(
            out,
            "SYNC period ({} ms bus, as a bus member of the bench receives it, its own \
             scheduling included): p50 {} ms, p99 {} ms, max {} ms over {} intervals; {} over \
             1.5 cycles{}.\n",
            ms(sync.cycle_ns),
            ms(sync.period.p50_ns),
            ms(sync.period.p99_ns),
            ms(sync.period.max_ns),
            sync.period.samples,
            sync.late,
            match sync.late_near_cpu_stall {
                Some(near) => format!(
                    ", {} of them within {} ms of a stall of one CPU (by chance {:.0} %), {} not",
                    near.near,
                    crate::record::STALL_MARGIN_NS / 1_000_000,
                    100.0 * near.by_chance,
                    near.losses - near.near
                ),
                None => String::new(),
            }
        );
    }
    let _ = writeln!(
        out,
        "Targets: end-to-end p99 ≤ 1 ms {} (p99 {} ms); no missed cycle in {} {} ({} missed). \
         Retargets: {} accepted, {} refused; controller at the end: {}. \
         Set points the bench's own subscription lost: {}.",
        verdict(run.latency_target_met()),
        ms(e2e.p99_ns),
        s.expected_frames,
        verdict(run.cycle_target_met()),
        l.total(),
        run.retargets_accepted,
        run.retargets_refused,
        run.final_state,
        s.bench_missed_setpoints
    );
    out
}

/// Side by side, with the ratio second / first where a ratio makes sense.
pub fn comparison_markdown(first: &RunReport, second: &RunReport) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "| | {} | {} | {} / {} |",
        first.label, second.label, second.label, first.label
    );
    let _ = writeln!(out, "|---|---:|---:|---:|");
    let ratio = |a: f64, b: f64| {
        if a > 0.0 {
            format!("{:.2}×", b / a)
        } else {
            "–".to_owned()
        }
    };
    let (a, b) = (first.summary.end_to_end(), second.summary.end_to_end());
    for (what, x, y) in [
        ("end to end p50 (ms)", a.p50_ns, b.p50_ns),
        ("end to end p99 (ms)", a.p99_ns, b.p99_ns),
        ("end to end max (ms)", a.max_ns, b.max_ns),
    ] {
        let _ = writeln!(
            out,
            "| {what} | {} | {} | {} |",
            ms(x),
            ms(y),
            ratio(x as f64, y as f64)
        );
    }
    for (stage_a, stage_b) in first.summary.stages.iter().zip(&second.summary.stages) {
        let _ = writeln!(
            out,
            "| {} alone p99 (ms) | {} | {} | {} |",
            stage_a.name,
            ms(stage_a.own.p99_ns),
            ms(stage_b.own.p99_ns),
            ratio(stage_a.own.p99_ns as f64, stage_b.own.p99_ns as f64)
        );
    }
    let _ = writeln!(
        out,
        "| missed cycles | {} | {} | |",
        first.summary.losses.total(),
        second.summary.losses.total()
    );
    let _ = writeln!(
        out,
        "| CPU, all processes (% of one core) | {:.1} | {:.1} | {} |",
        first.total_cpu_percent(),
        second.total_cpu_percent(),
        ratio(first.total_cpu_percent(), second.total_cpu_percent())
    );
    out
}

/// One kind of stall: how many, the longest, and the missed cycles near them.
fn stall_line(out: &mut String, what: &str, stalls: &[(u64, u64)], near: Coincidence) {
    let longest = stalls.iter().map(|(a, b)| b - a).max().unwrap_or(0);
    let _ = writeln!(
        out,
        "{what}: {} in the window, the longest {} ms. Of the {} missed cycles, {} lie within {} \
         ms of one; by chance alone {:.1} % of them would.\n",
        stalls.len(),
        ms(longest),
        near.losses,
        near.near,
        crate::record::STALL_MARGIN_NS / 1_000_000,
        100.0 * near.by_chance
    );
}

/// The machine alone (`--machine-only`): each probe's late wake-ups over `seconds` with
/// nothing of the cell running, and the stalls of every CPU at once.
pub fn machine_markdown(seconds: f64, probes: &[Vec<(u64, u64)>], realtime: bool) -> String {
    let longest = |gaps: &[(u64, u64)]| gaps.iter().map(|(a, b)| b - a).max().unwrap_or(0);
    let per_minute = |count: usize| count as f64 * 60.0 / seconds.max(f64::MIN_POSITIVE);
    let mut out = format!(
        "#### The machine alone: {seconds:.0} s, one probe thread per CPU sleeping 1 ms ({})\n\n\
         | CPU | late by more than {} ms | per minute | longest (ms) |\n|---|---:|---:|---:|\n",
        if realtime {
            "SCHED_FIFO 99: a late probe's CPU did not run"
        } else {
            "normal scheduling: a busy CPU can delay a probe too"
        },
        crate::record::PROBE_LATE_NS / 1_000_000,
    );
    for (cpu, gaps) in probes.iter().enumerate() {
        let _ = writeln!(
            out,
            "| {cpu} | {} | {:.1} | {} |",
            gaps.len(),
            per_minute(gaps.len()),
            ms(longest(gaps))
        );
    }
    let all = crate::record::all_stalled(probes);
    let _ = writeln!(
        out,
        "| all at once | {} | {:.1} | {} |",
        all.len(),
        per_minute(all.len()),
        ms(longest(&all))
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::Recorder;
    use vservo_messages::{FrameHeader, JointSetpoint, JointState, Stamp, TrackedFeatures};

    fn run(label: &str, write_after_ns: u64) -> RunReport {
        let mut recorder = Recorder::new();
        for sequence in 1..=50u64 {
            let stamp = Stamp {
                sequence,
                capture_time_ns: sequence * 10_000_000,
            };
            let capture = stamp.capture_time_ns;
            recorder.on_frame(&FrameHeader {
                stamp,
                publish_time_ns: capture + 100_000,
                ..FrameHeader::default()
            });
            recorder.on_features(&TrackedFeatures {
                stamp,
                frame_publish_time_ns: capture + 100_000,
                publish_time_ns: capture + 200_000,
                ..TrackedFeatures::default()
            });
            recorder.on_setpoint(&JointSetpoint {
                stamp,
                setpoint_sequence: sequence,
                publish_time_ns: capture + 300_000,
                ..JointSetpoint::default()
            });
            recorder.on_joint_state(&JointState {
                applied: stamp,
                sample_time_ns: capture + write_after_ns,
                write_time_ns: capture + write_after_ns,
                ..JointState::default()
            });
        }
        RunReport {
            label: label.into(),
            seconds: 0.5,
            summary: recorder.summarise(0, u64::MAX, 10_000_000),
            cpu: vec![ProcessCpu {
                name: "joints".into(),
                percent: 4.0,
                fifo_threads: 0,
            }],
            retargets_accepted: 1,
            retargets_refused: 0,
            final_state: "servoing".into(),
            stolen_ms: Some(170.0),
            probes_realtime: true,
        }
    }

    #[test]
    fn the_machine_table_counts_each_cpu_and_the_common_stalls() {
        const MS: u64 = 1_000_000;
        let probes = vec![
            vec![(10 * MS, 17 * MS), (100 * MS, 130 * MS)],
            vec![(120 * MS, 126 * MS)],
        ];
        let text = machine_markdown(30.0, &probes, true);
        assert!(text.contains("| 0 | 2 | 4.0 | 30.000 |"), "{text}");
        assert!(text.contains("| 1 | 1 | 2.0 | 6.000 |"), "{text}");
        assert!(text.contains("| all at once | 1 | 2.0 | 6.000 |"), "{text}");
        assert!(text.contains("SCHED_FIFO 99"));
    }

    #[test]
    fn the_verdicts_follow_the_measured_p99_and_losses() {
        let fast = run("fast", 900_000);
        assert!(fast.latency_target_met() && fast.cycle_target_met());
        let text = markdown(&fast);
        assert!(text.contains("stole 170 ms"), "{text}");
        assert!(
            text.contains("end-to-end p99 ≤ 1 ms **met** (p99 0.900 ms)"),
            "{text}"
        );
        assert!(text.contains("| **total** | **0** |"), "{text}");
        let slow = run("slow", 11_000_000);
        assert!(!slow.latency_target_met());
        assert!(markdown(&slow).contains("**not met** (p99 11.000 ms)"));
    }

    #[test]
    fn the_comparison_gives_ratios_second_over_first() {
        let text = comparison_markdown(&run("timer", 11_000_000), &run("triggered", 1_100_000));
        assert!(
            text.contains("| end to end p50 (ms) | 11.000 | 1.100 | 0.10× |"),
            "{text}"
        );
        assert!(
            text.contains("| CAN write alone p99 (ms) | 10.700 | 0.800 | 0.07× |"),
            "{text}"
        );
    }
}
