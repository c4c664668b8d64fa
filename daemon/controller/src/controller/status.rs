//! The status every operator answer carries, and the heap-free formatting of its texts.

use core::fmt::Write as _;

use vservo_math::pose::pose_vector_from_isometry;
use vservo_math::servo::LawKind;
use vservo_messages::{ControllerState, ControllerStatus, LatencyStatistics, LawCode, Text};

use super::Controller;

/// Formats into a fixed [`Text`] without touching the heap (cut at 120 bytes, at a character
/// boundary).
pub fn text(args: core::fmt::Arguments<'_>) -> Text {
    struct Writer {
        bytes: [u8; 120],
        len: usize,
    }
    impl core::fmt::Write for Writer {
        fn write_str(&mut self, s: &str) -> core::fmt::Result {
            for c in s.chars() {
                let mut buffer = [0; 4];
                let encoded = c.encode_utf8(&mut buffer).as_bytes();
                if self.len + encoded.len() > self.bytes.len() {
                    return Ok(());
                }
                self.bytes[self.len..self.len + encoded.len()].copy_from_slice(encoded);
                self.len += encoded.len();
            }
            Ok(())
        }
    }
    let mut writer = Writer {
        bytes: [0; 120],
        len: 0,
    };
    let _ = writer.write_fmt(args);
    Text(writer.bytes)
}

/// The state's name as logs and the status line show it.
pub(crate) fn state_name(state: ControllerState) -> &'static str {
    match state {
        ControllerState::Idle => "idle",
        ControllerState::Servoing => "servoing",
        ControllerState::Stopping => "stopping",
        ControllerState::Holding => "holding",
        ControllerState::Fault => "fault",
    }
}

fn law_code(kind: LawKind) -> u32 {
    match kind {
        LawKind::Pbvs => LawCode::Pbvs as u32,
        LawKind::Ibvs => LawCode::Ibvs as u32,
        LawKind::Hvs => LawCode::Hvs as u32,
    }
}

impl Controller {
    /// The status every response carries.
    pub fn status(&mut self) -> ControllerStatus {
        let goal = *self.task.goal();
        let pose = pose_vector_from_isometry(&goal.pose);
        let mut goal_features = [[0.0; 2]; vservo_messages::MAX_FEATURES];
        let n = self.config.model_len;
        goal_features[..n].copy_from_slice(&self.goal_pixels[..n]);
        let mut latency = [LatencyStatistics::default(); 4];
        for (out, window) in latency.iter_mut().zip(&mut self.latency) {
            *out = window.statistics();
        }
        latency[3] = self.joints.end_to_end;
        ControllerStatus {
            state: self.state as u32,
            law: law_code(self.task.kind()),
            goal_kind: self.goal_kind as u32,
            goal_feature_count: self.config.model_len as u32,
            goal_pose: pose.into(),
            goal_features,
            pose_error: self.pose_error,
            feature_error_norm: self.feature_error_norm,
            loop_rate_hz: if self.frame_interval_s > 0.0 {
                1.0 / self.frame_interval_s
            } else {
                0.0
            },
            latency,
            joints: self.joints,
            last_reason: text(format_args!("{}", self.last_reason)),
        }
    }
}
