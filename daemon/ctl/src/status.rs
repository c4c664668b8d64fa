//! The controller's status as a report: JSON for scripts (`status --json`) and a readable
//! table for people, both from the same [`StatusReport`] so they never disagree.

use std::collections::BTreeMap;
use std::fmt::Write;

use serde::Serialize;
use vservo_messages::{
    ControllerState, ControllerStatus, FAULT_LATCHED, GoalKind, JointState, JointStreamState,
    LatencyStatistics, LawCode, MAX_FEATURES, MAX_JOINTS, STAGES, drive_state_name,
};

/// Latency from frame capture to the end of one stage (µs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StageLatency {
    pub samples: u64,
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

impl From<&LatencyStatistics> for StageLatency {
    fn from(stats: &LatencyStatistics) -> Self {
        let us = |ns: u64| ns as f64 / 1e3;
        Self {
            samples: stats.samples,
            p50: us(stats.p50_ns),
            p99: us(stats.p99_ns),
            max: us(stats.max_ns),
        }
    }
}

/// The servo goal.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GoalReport {
    /// `none`, `pose`, `features` or `teach`.
    pub kind: String,
    /// W (cm, rad) for a pose goal.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pose: Option<[f64; 6]>,
    /// Normalised features for a features goal.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub features: Option<Vec<[f64; 2]>>,
}

/// The servo errors now.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorReport {
    /// Pose error (cm, rad).
    pub pose: [f64; 6],
    /// Norm of the feature error (pixels).
    pub feature_norm: f64,
}

/// One drive.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DriveReport {
    /// 1-based joint number (base to tip).
    pub joint: usize,
    /// rad.
    pub position: f64,
    /// CiA 402 state decoded from the statusword.
    pub state: String,
    /// The statusword as `0x....`.
    pub statusword: String,
    pub fault_bits: u32,
    /// Names of the set fault bits (empty: no fault).
    pub faults: Vec<String>,
    /// The statusword's warning bit (7): the drive runs, but reports a condition.
    pub warning: bool,
}

/// The CAN bus counters of the joint driver.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BusReport {
    pub frames_sent: u64,
    pub frames_received: u64,
    pub errors: u64,
    pub missed_cycles: u64,
    pub bus_off: bool,
    /// The CAN controller's error state (`error active`, `error warning`, `error passive`,
    /// `bus off`).
    pub error_state: &'static str,
    pub error_frames: u64,
    /// Cyclic frames dropped on a full transmit queue.
    pub dropped_frames: u64,
}

/// The joint driver as the controller last saw it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DrivesReport {
    /// What the joint driver does with the drives (`switched on, not enabled`,
    /// `operational`, `fault latched`, ...).
    pub mode: String,
    /// The fault the joint driver latched, in words (null without one).
    pub fault: Option<String>,
    /// How the joint driver treats the set-point stream (`waiting`, `fresh`, ...).
    pub stream: String,
    /// Frame sequence of the last set point written to the bus.
    pub applied_sequence: u64,
    /// Capture → CAN write (µs), as the joint driver measures it.
    pub end_to_end_us: StageLatency,
    pub bus: BusReport,
    pub joints: Vec<DriveReport>,
}

/// Everything `status` shows.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StatusReport {
    /// `idle`, `servoing`, `stopping`, `holding` or `fault`.
    pub state: String,
    /// `pbvs`, `ibvs`, `hvs`, or null before the first start.
    pub law: Option<String>,
    pub goal: GoalReport,
    pub errors: ErrorReport,
    pub loop_rate_hz: f64,
    /// Per stage of [`STAGES`]: capture → end of that stage (µs).
    pub latency_us: BTreeMap<&'static str, StageLatency>,
    pub drives: DrivesReport,
    /// Why the last transition happened.
    pub last_reason: String,
}

fn state_name(code: u32) -> String {
    match ControllerState::from_code(code) {
        Some(ControllerState::Idle) => "idle".into(),
        Some(ControllerState::Servoing) => "servoing".into(),
        Some(ControllerState::Stopping) => "stopping".into(),
        Some(ControllerState::Holding) => "holding".into(),
        Some(ControllerState::Fault) => "fault".into(),
        None => format!("unknown ({code})"),
    }
}

/// The law's name as `start --law` takes it.
pub fn law_name(code: u32) -> Option<String> {
    match LawCode::from_code(code) {
        Some(LawCode::Pbvs) => Some("pbvs".into()),
        Some(LawCode::Ibvs) => Some("ibvs".into()),
        Some(LawCode::Hvs) => Some("hvs".into()),
        None if code == 0 => None,
        None => Some(format!("unknown ({code})")),
    }
}

fn stream_name(joints: &JointState) -> String {
    let code = joints.stream_state;
    match JointStreamState::from_code(code) {
        Some(JointStreamState::Waiting) => "waiting".into(),
        Some(JointStreamState::Fresh) => "fresh".into(),
        Some(JointStreamState::Holding) => "holding".into(),
        Some(JointStreamState::Stopped) => "stopped".into(),
        Some(JointStreamState::Refused) => format!(
            "refused set point {}: joint {} increment {} above the {} allowed",
            joints.refused_sequence,
            joints.refused_joint + 1,
            joints.refused_increment,
            joints.refused_limit
        ),
        None => format!("unknown ({code})"),
    }
}

/// CiA 301 error register bits (low byte of `fault_bits`) and the joint driver's own.
const FAULT_NAMES: [(u32, &str); 8] = [
    (1 << 0, "generic"),
    (1 << 1, "current"),
    (1 << 2, "voltage"),
    (1 << 3, "temperature"),
    (1 << 4, "communication"),
    (1 << 5, "device profile"),
    (1 << 7, "manufacturer"),
    (FAULT_LATCHED, "latched by the joint driver"),
];

fn fault_names(bits: u32) -> Vec<String> {
    let mut names: Vec<String> = FAULT_NAMES
        .iter()
        .filter(|(bit, _)| bits & bit != 0)
        .map(|(_, name)| (*name).to_owned())
        .collect();
    let known = FAULT_NAMES.iter().fold(0, |all, (bit, _)| all | bit);
    if bits & !known != 0 {
        names.push(format!("other {:#x}", bits & !known));
    }
    names
}

impl StatusReport {
    pub fn new(status: &ControllerStatus) -> Self {
        let goal_kind = GoalKind::from_code(status.goal_kind);
        let feature_count = (status.goal_feature_count as usize).min(MAX_FEATURES);
        let goal = GoalReport {
            kind: match goal_kind {
                Some(GoalKind::None) => "none".into(),
                Some(GoalKind::Pose) => "pose".into(),
                Some(GoalKind::Features) => "features".into(),
                Some(GoalKind::Teach) => "teach".into(),
                None => format!("unknown ({})", status.goal_kind),
            },
            pose: (goal_kind == Some(GoalKind::Pose)).then_some(status.goal_pose),
            features: matches!(goal_kind, Some(GoalKind::Features | GoalKind::Teach))
                .then(|| status.goal_features[..feature_count].to_vec()),
        };
        let joints = &status.joints;
        let count = (joints.count as usize).min(MAX_JOINTS);
        let drives = DrivesReport {
            mode: vservo_messages::drives_mode_name(joints.drives_mode).to_owned(),
            fault: Some(joints.fault.as_str())
                .filter(|text| !text.is_empty())
                .map(str::to_owned),
            stream: stream_name(joints),
            applied_sequence: joints.applied.sequence,
            end_to_end_us: StageLatency::from(&joints.end_to_end),
            bus: BusReport {
                frames_sent: joints.bus.frames_sent,
                frames_received: joints.bus.frames_received,
                errors: joints.bus.errors,
                missed_cycles: joints.bus.missed_cycles,
                bus_off: joints.bus.bus_off != 0,
                error_state: vservo_messages::bus_error_state_name(joints.bus.error_state),
                error_frames: joints.bus.error_frames,
                dropped_frames: joints.bus.dropped_frames,
            },
            joints: (0..count)
                .map(|i| DriveReport {
                    joint: i + 1,
                    position: joints.positions[i],
                    state: drive_state_name(joints.statuswords[i]).to_owned(),
                    statusword: format!("{:#06x}", joints.statuswords[i]),
                    fault_bits: joints.fault_bits[i],
                    faults: fault_names(joints.fault_bits[i]),
                    warning: joints.statuswords[i] & 0x80 != 0,
                })
                .collect(),
        };
        Self {
            state: state_name(status.state),
            law: law_name(status.law),
            goal,
            errors: ErrorReport {
                pose: status.pose_error,
                feature_norm: status.feature_error_norm,
            },
            loop_rate_hz: status.loop_rate_hz,
            latency_us: STAGES
                .iter()
                .zip(&status.latency)
                .map(|(stage, stats)| (*stage, StageLatency::from(stats)))
                .collect(),
            drives,
            last_reason: status.last_reason.as_str().to_owned(),
        }
    }

    /// Pretty JSON with a trailing newline.
    pub fn to_json(&self) -> String {
        let mut text = serde_json::to_string_pretty(self)
            .unwrap_or_else(|error| format!("{{\"error\": \"{error}\"}}"));
        text.push('\n');
        text
    }

    /// The readable table.
    pub fn to_table(&self) -> String {
        let mut out = String::new();
        let pose = |w: &[f64; 6]| {
            format!(
                "X {:.3} Y {:.3} Z {:.3} cm  φ {:.4} α {:.4} ψ {:.4} rad",
                w[0], w[1], w[2], w[3], w[4], w[5]
            )
        };
        let goal = match (&self.goal.pose, &self.goal.features) {
            (Some(w), _) => format!("pose  {}", pose(w)),
            (None, Some(features)) => {
                let list: Vec<String> = features
                    .iter()
                    .map(|[x, y]| format!("({x:.4}, {y:.4})"))
                    .collect();
                format!("{} {}", self.goal.kind, list.join(" "))
            }
            (None, None) => self.goal.kind.clone(),
        };
        let rows = [
            ("state", self.state.clone()),
            ("law", self.law.clone().unwrap_or_else(|| "-".into())),
            ("goal", goal),
            (
                "pose error",
                format!(
                    "t ({:.3}, {:.3}, {:.3}) cm  r ({:.4}, {:.4}, {:.4}) rad",
                    self.errors.pose[0],
                    self.errors.pose[1],
                    self.errors.pose[2],
                    self.errors.pose[3],
                    self.errors.pose[4],
                    self.errors.pose[5]
                ),
            ),
            (
                "feature error",
                format!("{:.3} px", self.errors.feature_norm),
            ),
            ("loop rate", format!("{:.1} Hz", self.loop_rate_hz)),
            (
                "last reason",
                if self.last_reason.is_empty() {
                    "-".into()
                } else {
                    self.last_reason.clone()
                },
            ),
        ];
        for (name, value) in rows {
            let _ = writeln!(out, "{name:<14} {value}");
        }
        let _ = writeln!(out, "\nlatency from capture (µs)");
        let _ = writeln!(
            out,
            "{:<14} {:>9} {:>10} {:>10} {:>10}",
            "stage", "samples", "p50", "p99", "max"
        );
        let mut stage_row = |name: &str, stats: &StageLatency| {
            let _ = writeln!(
                out,
                "{name:<14} {:>9} {:>10.1} {:>10.1} {:>10.1}",
                stats.samples, stats.p50, stats.p99, stats.max
            );
        };
        for stage in STAGES {
            if let Some(stats) = self.latency_us.get(stage) {
                stage_row(stage, stats);
            }
        }
        // The joint driver's own capture → CAN-write measurement, over its window.
        stage_row("end-to-end", &self.drives.end_to_end_us);
        let drives = &self.drives;
        let _ = writeln!(
            out,
            "\ndrives: {}; stream {}, last applied frame {}",
            drives.mode, drives.stream, drives.applied_sequence
        );
        if let Some(fault) = &drives.fault {
            let _ = writeln!(out, "drive fault: {fault}");
        }
        let _ = writeln!(
            out,
            "{:<6} {:>12} {:<24} {:<11} faults",
            "joint", "position", "state", "statusword"
        );
        for drive in &drives.joints {
            let mut faults = if drive.faults.is_empty() {
                "-".to_owned()
            } else {
                drive.faults.join(", ")
            };
            if drive.warning {
                faults.push_str(" (warning)");
            }
            let _ = writeln!(
                out,
                "{:<6} {:>12.6} {:<24} {:<11} {faults}",
                drive.joint, drive.position, drive.state, drive.statusword
            );
        }
        let bus = &drives.bus;
        let _ = writeln!(
            out,
            "bus: {}, {} sent, {} received, {} errors, {} error frames, {} dropped, {} missed cycles{}",
            bus.error_state,
            bus.frames_sent,
            bus.frames_received,
            bus.errors,
            bus.error_frames,
            bus.dropped_frames,
            bus.missed_cycles,
            if bus.bus_off { ", BUS OFF" } else { "" }
        );
        out
    }
}
