//! Figures from the recorded ground truth: pose error to a goal, settle time, joint
//! velocities from successive truth joint positions, overshoot after a stop, the largest
//! joint step relative to the velocity limit; and from the joint states, how the joint
//! driver supervised a set-point stream that ended.

use std::time::Duration;

use nalgebra::{Isometry3, SVector};
use vservo_messages::{JointStreamState, MAX_JOINTS};

use crate::{SetpointSample, StateSample, TruthSample};

/// W = (X, Y, Z, φ, α, ψ) (cm, rad) as the object-in-camera transform.
pub fn pose(w: &[f64; 6]) -> Isometry3<f64> {
    vservo_math::pose::isometry_from_pose_vector(&SVector::<f64, 6>::from_column_slice(w))
}

/// How far an object-in-camera pose is from a goal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseError {
    /// |t − t*| (cm).
    pub translation_cm: f64,
    /// Angle of R*ᵀ·R (rad).
    pub rotation_rad: f64,
}

impl PoseError {
    pub fn between(actual: &Isometry3<f64>, goal: &Isometry3<f64>) -> Self {
        Self {
            translation_cm: (actual.translation.vector - goal.translation.vector).norm(),
            rotation_rad: goal.rotation.angle_to(&actual.rotation),
        }
    }

    pub fn within(&self, tolerance: &PoseError) -> bool {
        self.translation_cm <= tolerance.translation_cm
            && self.rotation_rad <= tolerance.rotation_rad
    }
}

/// The convergence criterion of the tests: 0.1 cm and 0.005 rad.
pub const CONVERGED: PoseError = PoseError {
    translation_cm: 0.1,
    rotation_rad: 0.005,
};

/// Seconds between two truths (by the cell's deadlines, not by when they were received).
pub fn seconds_between(a: &TruthSample, b: &TruthSample) -> f64 {
    b.time_ns.saturating_sub(a.time_ns) as f64 * 1e-9
}

/// The settle time (`vservo_math::figures::settled`): from the first of `truths` to when the
/// pose last entered `tolerance` of `goal` and stayed there up to the last sample, if that
/// holds for at least `hold` up to the last sample.
pub fn settle_time(
    truths: &[TruthSample],
    goal: &Isometry3<f64>,
    tolerance: &PoseError,
    hold: Duration,
) -> Option<Duration> {
    let first = truths.first()?;
    let last = truths.last()?;
    let settled = vservo_math::figures::settled(
        truths,
        |t| seconds_between(first, t),
        |t| PoseError::between(&t.object_in_camera, goal).within(tolerance),
    )?;
    let at = &truths[settled.index];
    (seconds_between(at, last) >= hold.as_secs_f64())
        .then(|| Duration::from_secs_f64(seconds_between(first, at)))
}

/// The error of the last truth to `goal`.
pub fn final_error(truths: &[TruthSample], goal: &Isometry3<f64>) -> Option<PoseError> {
    truths
        .last()
        .map(|t| PoseError::between(&t.object_in_camera, goal))
}

/// Joint velocities (rad/s) between successive truths, at the later one's time.
pub fn joint_velocities(truths: &[TruthSample]) -> Vec<(u64, [f64; MAX_JOINTS])> {
    truths
        .windows(2)
        .filter_map(|pair| {
            let dt = seconds_between(&pair[0], &pair[1]);
            (dt > 0.0).then(|| {
                let mut v = [0.0; MAX_JOINTS];
                for (i, v) in v.iter_mut().enumerate() {
                    *v = (pair[1].joints[i] - pair[0].joints[i]) / dt;
                }
                (pair[1].time_ns, v)
            })
        })
        .collect()
}

/// One drive count of the shipped joints files (100 000 counts/rad): the resolution of the
/// truth's joints and of the RPDO targets.
pub const DRIVE_COUNT_RAD: f64 = 1e-5;

/// Per joint, the largest speed (rad/s: increment ÷ `period_s`) the set points published from
/// one period before `from_ns` to `to_ns` command — the speed a stop ramps down from, as the
/// arm may still accelerate until the controller has the command.
pub fn commanded_speeds(
    setpoints: &[SetpointSample],
    from_ns: u64,
    to_ns: u64,
    period_s: f64,
) -> [f64; MAX_JOINTS] {
    let period_ns = (period_s * 1e9) as u64;
    let mut speeds = [0.0_f64; MAX_JOINTS];
    for set_point in setpoints
        .iter()
        .filter(|s| s.publish_time_ns + period_ns >= from_ns && s.publish_time_ns <= to_ns)
    {
        for (v, d) in speeds.iter_mut().zip(&set_point.increments) {
            *v = v.max(d.abs() / period_s);
        }
    }
    speeds
}

/// The largest joint speed (rad/s) of a velocity sample.
pub fn speed(v: &[f64; MAX_JOINTS]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// How the arm came to rest after a stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopFigures {
    /// Joint velocities at the stop (the last sample before it).
    pub initial: [f64; MAX_JOINTS],
    /// Largest velocity against a joint's initial direction after the stop (rad/s) — among
    /// joints that were moving faster than the noise.
    pub largest_reversal: f64,
    /// Time from the stop to the first sample after which every joint stays below the noise.
    pub at_rest_after: Option<Duration>,
    /// Time from the stop to the end of the samples.
    pub observed: Duration,
}

/// Stop figures from truths spanning the stop (`stop_ns`: when it was commanded, on the
/// truth clock); `noise` (rad/s) is what one count of jitter per period looks like.
pub fn stop_figures(truths: &[TruthSample], stop_ns: u64, noise: f64) -> Option<StopFigures> {
    let velocities = joint_velocities(truths);
    let before = velocities.iter().rposition(|(t, _)| *t <= stop_ns)?;
    let initial = velocities[before].1;
    let after = &velocities[before + 1..];
    let mut largest_reversal: f64 = 0.0;
    for (_, v) in after {
        for joint in 0..MAX_JOINTS {
            if initial[joint].abs() > noise {
                largest_reversal = largest_reversal.max(-initial[joint].signum() * v[joint]);
            }
        }
    }
    let moving = after.iter().rposition(|(_, v)| speed(v) > noise);
    let at_rest_after = match moving {
        Some(i) if i + 1 < after.len() => Some(after[i + 1].0),
        Some(_) => None,
        None => after.first().map(|(t, _)| *t),
    }
    .map(|t| Duration::from_nanos(t.saturating_sub(stop_ns)));
    let observed = Duration::from_nanos(after.last().map_or(0, |(t, _)| t.saturating_sub(stop_ns)));
    Some(StopFigures {
        initial,
        largest_reversal,
        at_rest_after,
        observed,
    })
}

/// The largest joint step between successive truths as a fraction of what the velocity
/// limit allows over that interval (1.0 = exactly the limit), with `quantum` (rad, the
/// drives' count) allowed on top; and the index of the later truth.
pub fn largest_step_ratio(
    truths: &[TruthSample],
    max_velocity: &[f64],
    quantum: f64,
) -> (f64, usize) {
    let mut worst = (0.0, 0);
    for (i, pair) in truths.windows(2).enumerate() {
        let dt = seconds_between(&pair[0], &pair[1]);
        for (joint, vmax) in max_velocity.iter().enumerate().take(MAX_JOINTS) {
            let step = (pair[1].joints[joint] - pair[0].joints[joint]).abs();
            let ratio = (step - quantum).max(0.0) / (vmax * dt);
            if ratio > worst.0 {
                worst = (ratio, i + 1);
            }
        }
    }
    worst
}

/// The largest joint displacement (rad) over `truths` from the first one.
pub fn largest_displacement(truths: &[TruthSample]) -> f64 {
    let Some(first) = truths.first() else {
        return 0.0;
    };
    truths.iter().fold(0.0, |m, t| {
        (0..MAX_JOINTS).fold(m, |m, j| m.max((t.joints[j] - first.joints[j]).abs()))
    })
}

/// The camera's retreat (`vservo_math::figures::retreat`): how far the object depth Z (cm)
/// went beyond both the first truth's and `goal_depth`.
pub fn retreat_cm(truths: &[TruthSample], goal_depth: f64) -> f64 {
    let Some(first) = truths.first() else {
        return 0.0;
    };
    vservo_math::figures::retreat(
        truths.iter().map(|t| t.object_in_camera.translation.z),
        first.object_in_camera.translation.z,
        goal_depth,
    )
}

/// How a path of joint positions approaches a goal, by the largest joint distance to it
/// (rad, the max over joints): at the first and the last position, and the largest amount
/// by which it rose above its smallest value so far (moving away from the goal).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Approach {
    pub start: f64,
    pub end: f64,
    pub largest_retreat: f64,
}

/// [`Approach`] of `path` (joint positions, rad) towards `goal`; `None` for an empty path.
pub fn approach<'a>(path: impl IntoIterator<Item = &'a [f64]>, goal: &[f64]) -> Option<Approach> {
    let distance = |q: &[f64]| {
        q.iter()
            .zip(goal)
            .fold(0.0, |m: f64, (q, g)| m.max((q - g).abs()))
    };
    let mut path = path.into_iter();
    let start = distance(path.next()?);
    let mut figures = Approach {
        start,
        end: start,
        largest_retreat: 0.0,
    };
    let mut closest = start;
    for q in path {
        let d = distance(q);
        closest = closest.min(d);
        figures.largest_retreat = figures.largest_retreat.max(d - closest);
        figures.end = d;
    }
    Some(figures)
}

/// How the joint driver treated a set-point stream that ended, in its own bus cycles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamEnd {
    /// The cycle that wrote the last set point.
    pub applied_cycle: u64,
    /// The first cycle seen Holding and the first seen Stopped.
    pub holding_cycle: u64,
    pub stopped_cycle: u64,
    /// States of the stream's end checked (those counting from `applied_cycle`).
    pub states: usize,
}

/// Checks the end of a set-point stream against the joint driver's supervision, exactly and
/// by cycles: counted from the cycle that wrote the last set point, every state is Fresh
/// for `stale_cycles` cycles, then Holding until `stop_cycles`, then Stopped. `states` are
/// those from before the stream ended until before anything resumes it; the stream's end
/// is the first Holding state counted from the last set point that was held. A hold the
/// stream came back from (the controller's own stop set points arriving after the driver
/// already held, both stale after the same 50 ms) is not the end. A state lost by the
/// subscriber is no error (each one names its own cycle and the cycle it counts from), but
/// one Holding and one Stopped must be seen.
pub fn stream_end(
    states: &[StateSample],
    stale_cycles: u64,
    stop_cycles: u64,
) -> Result<StreamEnd, String> {
    let holding = |s: &&StateSample| s.stream == Some(JointStreamState::Holding);
    let applied_cycle = states
        .iter()
        .rev()
        .find(holding)
        .ok_or("never Holding")?
        .applied_cycle;
    let first_holding = states
        .iter()
        .filter(holding)
        .find(|s| s.applied_cycle == applied_cycle)
        .expect("the last Holding state is one");
    if applied_cycle == 0 {
        return Err(format!("Holding before any set point: {first_holding:?}"));
    }
    let mut checked = 0;
    let mut stopped_cycle = None;
    for state in states.iter().filter(|s| s.applied_cycle == applied_cycle) {
        let age = state.cycle.saturating_sub(applied_cycle);
        let expected = if age < stale_cycles {
            JointStreamState::Fresh
        } else if age < stop_cycles {
            JointStreamState::Holding
        } else {
            JointStreamState::Stopped
        };
        if state.stream != Some(expected) {
            return Err(format!(
                "{age} cycles after the last set point (cycle {applied_cycle}): {:?}, expected \
                 {expected:?} (stale after {stale_cycles}, stopped after {stop_cycles})",
                state.stream
            ));
        }
        if expected == JointStreamState::Stopped && stopped_cycle.is_none() {
            stopped_cycle = Some(state.cycle);
        }
        checked += 1;
    }
    Ok(StreamEnd {
        applied_cycle,
        holding_cycle: first_holding.cycle,
        stopped_cycle: stopped_cycle.ok_or("never Stopped")?,
        states: checked,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    #[test]
    fn commanded_speeds_take_the_set_points_from_a_period_before_the_window() {
        let set_point = |publish_time_ns: u64, increment: f64| {
            let mut increments = [0.0; MAX_JOINTS];
            increments[1] = increment;
            SetpointSample {
                received: Instant::now(),
                sequence: 0,
                frame_sequence: 0,
                publish_time_ns,
                increments,
            }
        };
        // Period 10 ms, window 100..120 ms: the set point at 90 ms counts, 80 and 130 do not.
        let setpoints = [
            set_point(80_000_000, 0.009),
            set_point(90_000_000, -0.002),
            set_point(110_000_000, 0.001),
            set_point(130_000_000, 0.005),
        ];
        let speeds = commanded_speeds(&setpoints, 100_000_000, 120_000_000, 0.01);
        assert!((speeds[1] - 0.2).abs() < 1e-12, "{speeds:?}");
        assert_eq!(speeds[0], 0.0);
    }

    fn truth(ns: u64, z: f64, q0: f64) -> TruthSample {
        let mut joints = [0.0; MAX_JOINTS];
        joints[0] = q0;
        TruthSample {
            received: Instant::now(),
            sequence: ns / 10_000_000,
            time_ns: ns,
            object_in_camera: pose(&[0.0, 0.0, z, 0.0, 0.0, 0.0]),
            joints,
        }
    }

    #[test]
    fn settle_time_is_the_first_sample_of_the_final_stretch_within_tolerance() {
        let goal = pose(&[0.0, 0.0, 30.0, 0.0, 0.0, 0.0]);
        let truths: Vec<_> = (0..100)
            .map(|k| truth(k * 10_000_000, if k < 40 { 31.0 } else { 30.05 }, 0.0))
            .collect();
        let settled = settle_time(&truths, &goal, &CONVERGED, Duration::from_millis(500)).unwrap();
        assert_eq!(settled, Duration::from_millis(400));
        assert!(settle_time(&truths, &goal, &CONVERGED, Duration::from_secs(1)).is_none());
    }

    #[test]
    fn a_reversal_after_the_stop_is_measured() {
        // q0 moves at +1 rad/s, stops, then comes back at 0.5 rad/s.
        let mut q = 0.0;
        let truths: Vec<_> = (0..40)
            .map(|k| {
                q += match k {
                    0..10 => 0.01,
                    10..20 => 0.0,
                    _ if k < 25 => -0.005,
                    _ => 0.0,
                };
                truth(k * 10_000_000, 30.0, q)
            })
            .collect();
        let figures = stop_figures(&truths, 95_000_000, 0.002).unwrap();
        assert!((figures.initial[0] - 1.0).abs() < 1e-9);
        assert!((figures.largest_reversal - 0.5).abs() < 1e-9);
        assert_eq!(figures.at_rest_after, Some(Duration::from_millis(155)));
        let (ratio, _) = largest_step_ratio(&truths, &[0.5; 6], 0.0);
        assert!((ratio - 2.0).abs() < 1e-9);
        assert!((retreat_cm(&truths, 30.0)).abs() < 1e-12);
    }

    #[test]
    fn an_approach_measures_the_distance_left_and_any_move_away() {
        let goal = [1.0, 0.0];
        let path = [[0.0, 0.0], [0.5, 0.1], [0.6, 0.3], [0.9, 0.05], [1.0, 0.0]];
        let figures = approach(path.iter().map(|q| &q[..]), &goal).unwrap();
        assert_eq!(figures.start, 1.0);
        assert_eq!(figures.end, 0.0);
        // 0.5 away, then 0.4 (joint 0) — closer; then 0.3 (joint 1) and 0.1: never back.
        assert!(figures.largest_retreat.abs() < 1e-12);
        let back = [[0.0, 0.0], [0.8, 0.0], [0.5, 0.0], [1.0, 0.0]];
        let figures = approach(back.iter().map(|q| &q[..]), &goal).unwrap();
        assert!((figures.largest_retreat - 0.3).abs() < 1e-12);
    }

    fn state(cycle: u64, applied_cycle: u64, stream: JointStreamState) -> StateSample {
        StateSample {
            received: Instant::now(),
            sample_time_ns: cycle * 10_000_000,
            cycle,
            applied_cycle,
            stream: Some(stream),
            positions: [0.0; MAX_JOINTS],
            missed_cycles: 0,
            fault_bits: 0,
        }
    }

    /// Set points up to cycle 10, stale after 3 cycles, stopped after 8: the states of
    /// cycles 5..=25 as the driver publishes them.
    fn ended_stream() -> Vec<StateSample> {
        use JointStreamState::{Fresh, Holding, Stopped};
        (5..=25)
            .map(|cycle| match cycle {
                ..=10 => state(cycle, cycle, Fresh),
                11..=12 => state(cycle, 10, Fresh),
                13..=17 => state(cycle, 10, Holding),
                _ => state(cycle, 10, Stopped),
            })
            .collect()
    }

    #[test]
    fn a_hold_the_stream_came_back_from_is_not_its_end() {
        use JointStreamState::{Fresh, Holding};
        // Held at cycles 1-2 (last set point at cycle -2), then set points again up to 10.
        let mut states = vec![
            state(1, 0, Holding),
            state(2, 0, Holding),
            state(3, 3, Fresh),
        ];
        states.extend(ended_stream().into_iter().filter(|s| s.cycle > 3));
        let end = stream_end(&states, 3, 8).unwrap();
        assert_eq!((end.applied_cycle, end.holding_cycle), (10, 13));
    }

    #[test]
    fn stream_end_counts_the_cycles_from_the_last_set_point() {
        let end = stream_end(&ended_stream(), 3, 8).unwrap();
        assert_eq!(
            end,
            StreamEnd {
                applied_cycle: 10,
                holding_cycle: 13,
                stopped_cycle: 18,
                states: 16,
            }
        );
        // States lost by the subscriber (the last set point's own, the first Holding) change
        // nothing but the first cycles seen.
        let mut lossy = ended_stream();
        lossy.retain(|s| s.cycle != 10 && s.cycle != 13);
        let end = stream_end(&lossy, 3, 8).unwrap();
        assert_eq!((end.holding_cycle, end.stopped_cycle), (14, 18));
    }

    #[test]
    fn stream_end_finds_a_transition_a_cycle_off() {
        // Holding one cycle early, Stopped one cycle late.
        let mut early = ended_stream();
        early[7].stream = Some(JointStreamState::Holding);
        let error = stream_end(&early, 3, 8).unwrap_err();
        assert!(error.starts_with("2 cycles after"), "{error}");
        let mut late = ended_stream();
        late[13].stream = Some(JointStreamState::Holding);
        let error = stream_end(&late, 3, 8).unwrap_err();
        assert!(error.starts_with("8 cycles after"), "{error}");
        let never_stopped: Vec<_> = ended_stream().into_iter().take(12).collect();
        assert_eq!(
            stream_end(&never_stopped, 3, 8).unwrap_err(),
            "never Stopped"
        );
    }
}
