//! The closed-loop scenarios that run both on the host (user-space bus, 100 Hz) and in the
//! HIL guest (vcan0, a slower rate): each drives a cell that is up and returns the figures,
//! judged by the cell's ground truth; the tests assert on them. Waits go by the cell's
//! truths (its cycles), not by wall time, except for the time-outs that detect a hang.

use std::time::{Duration, Instant};

use vservo_messages::JointStreamState;

use crate::analysis::{
    CONVERGED, DRIVE_COUNT_RAD, PoseError, StreamEnd, final_error, joint_velocities,
    largest_displacement, largest_step_ratio, pose, seconds_between, settle_time, speed,
    stream_end,
};
use crate::{Cell, HarnessError, SetpointSample, StateSample, TruthSample};

/// How long a pose must stay within [`CONVERGED`] to count as settled, at the shipped rate
/// (a slowed cell holds `time_scale` times longer: its motion is that much slower).
pub const HOLD: Duration = Duration::from_secs(1);

/// How a run settled on a goal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settled {
    /// From the first truth considered to the first of the final stretch within [`CONVERGED`].
    pub after: Duration,
    /// The true error at the last truth.
    pub final_error: PoseError,
    /// Truths considered, and the joints at the last one (rad).
    pub truths: usize,
    pub last: TruthSample,
}

impl Cell {
    /// Waits until the true object pose, from the truths received since `since`, settles
    /// within [`CONVERGED`] of `goal` and stays there for [`HOLD`] × the cell's
    /// `time_scale` (by the truths' cell time); at most `timeout`. On a time-out the error shows the true error once a second
    /// and the controller's status.
    pub fn converge(
        &self,
        goal: &[f64; 6],
        since: Instant,
        timeout: Duration,
        what: &str,
    ) -> Result<Settled, HarnessError> {
        let goal_pose = pose(goal);
        let hold = HOLD.mul_f64(self.settings().time_scale);
        let result = self.wait_for(what, timeout, |record| {
            let truths = record.truths_since(since);
            let after = settle_time(truths, &goal_pose, &CONVERGED, hold)?;
            Some(Settled {
                after,
                final_error: final_error(truths, &goal_pose)?,
                truths: truths.len(),
                last: *truths.last()?,
            })
        });
        match result {
            Ok(settled) => Ok(settled),
            Err(error) => {
                let record = self.record()?;
                let truths = record.truths_since(since);
                let last = final_error(truths, &goal_pose);
                let mut history = Vec::new();
                let mut previous: Option<&TruthSample> = None;
                for truth in truths {
                    if previous.is_none_or(|p| seconds_between(p, truth) >= 1.0) {
                        let e = PoseError::between(&truth.object_in_camera, &goal_pose);
                        history.push(format!(
                            "{:.2} cm/{:.3} rad",
                            e.translation_cm, e.rotation_rad
                        ));
                        previous = Some(truth);
                    }
                }
                drop(record);
                let status = self.status().map(|s| s.to_string()).unwrap_or_default();
                Err(HarnessError::NotConverged {
                    what: format!(
                        "{what}: {error}; last true error {last:?}; once a second: {}; controller {status}",
                        history.join(", ")
                    ),
                })
            }
        }
    }

    /// The first truth's error to the start view `w0`.
    pub fn start_view_error(&self, w0: &[f64; 6]) -> Result<PoseError, HarnessError> {
        let first = self.wait_for("the first truth", Duration::from_secs(30), |r| {
            r.truths.first().copied()
        })?;
        Ok(PoseError::between(&first.object_in_camera, &pose(w0)))
    }

    /// Waits (at most `timeout`) until the fastest joint moves faster than `speed_rad_s`
    /// between the last two truths received since `since`.
    pub fn wait_for_motion(
        &self,
        since: Instant,
        speed_rad_s: f64,
        timeout: Duration,
    ) -> Result<(), HarnessError> {
        self.wait_for("motion", timeout, |r| {
            let truths = r.truths_since(since);
            joint_velocities(&truths[truths.len().saturating_sub(2)..])
                .last()
                .filter(|(_, v)| speed(v) > speed_rad_s)
                .map(|_| ())
        })
    }

    /// Waits until `cycles` more truths have arrived than now (the cell's own clock).
    pub fn wait_cycles(&self, cycles: usize, timeout: Duration) -> Result<(), HarnessError> {
        let target = self.record()?.truths.len() + cycles;
        self.wait_for("cell cycles", timeout, |r| {
            (r.truths.len() >= target).then_some(())
        })
    }
}

/// How long `start` is retried at least (the controller refuses it until the tracker has
/// fresh features; a loaded TCG guest took longer than 30 s once): the scenario's own
/// time-out if longer.
const START_PATIENCE: Duration = Duration::from_secs(30);

/// The goal the retarget scenario moves to mid-run, as `vservoctl retarget --pose` takes it.
pub const RETARGET_GOAL: [f64; 6] = [-1.0, 1.0, 33.0, 0.2, -0.15, 0.1];

/// The figures of [`servo_under`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Convergence {
    pub settled: Settled,
    /// When `start` was sent.
    pub started: Instant,
}

/// `start --law LAW` (retried until the controller accepts it) and the convergence to the
/// controller's start-up goal.
pub fn servo_under(cell: &Cell, law: &str, timeout: Duration) -> Result<Convergence, HarnessError> {
    let goal = cell.settings().goal;
    let started = Instant::now();
    cell.enable_and_start(&["start", "--law", law], START_PATIENCE.max(timeout))?;
    let settled = cell.converge(&goal, started, timeout, &format!("{law} convergence"))?;
    Ok(Convergence { settled, started })
}

/// The figures of [`retarget_mid_run`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Retarget {
    pub started: Instant,
    pub retargeted: Instant,
    /// The true error to the first goal when the retarget was sent.
    pub at_retarget: PoseError,
    pub settled: Settled,
}

/// `start` (the default law), and once the arm moves (faster than 0.05 rad/s) and 0.2 s of
/// cell time later (both in slow motion on a slowed cell: ÷ and × its `time_scale`; still
/// far from the first goal: the caller checks `at_retarget`), `before_retarget` and then
/// `retarget --pose` to [`RETARGET_GOAL`]; then the convergence to it.
pub fn retarget_mid_run(
    cell: &Cell,
    timeout: Duration,
    before_retarget: impl FnOnce(),
) -> Result<Retarget, HarnessError> {
    let first_goal = pose(&cell.settings().goal);
    let started = Instant::now();
    cell.enable_and_start(&["start"], START_PATIENCE.max(timeout))?;
    let scale = cell.settings().time_scale;
    cell.wait_for_motion(started, 0.05 / scale, timeout)?;
    cell.wait_cycles(
        (0.2 * scale * cell.settings().rate_hz).ceil() as usize,
        timeout,
    )?;
    let at_retarget = {
        let record = cell.record()?;
        let last = record
            .last_truth()
            .ok_or_else(|| HarnessError::Recorder("no truth".into()))?;
        PoseError::between(&last.object_in_camera, &first_goal)
    };
    before_retarget();
    let retargeted = Instant::now();
    let goal = RETARGET_GOAL.map(|v| v.to_string()).join(",");
    cell.ctl(&["retarget", "--pose", &goal])?;
    let settled = cell.converge(
        &RETARGET_GOAL,
        retargeted,
        timeout,
        "convergence to the new goal",
    )?;
    Ok(Retarget {
        started,
        retargeted,
        at_retarget,
        settled,
    })
}

/// What [`kill_and_restart`] may mark (in a bus log, say) just before it happens.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KillEvent {
    Kill,
    /// The launcher has restarted the victim; the quiet cycles begin.
    Restarted,
    Start,
}

/// The figures of [`kill_and_restart`].
#[derive(Debug, Clone, PartialEq)]
pub struct KillAndRestart {
    pub killed: Instant,
    pub new_pid: u32,
    /// The last set point received before the joint driver held, and its first Holding and
    /// first Stopped states after the kill.
    pub last_set_point: SetpointSample,
    pub holding: StateSample,
    pub stopped: StateSample,
    /// The joint driver's supervision of the stream the kill ended, checked cycle by cycle
    /// against `[stream]` ([`stream_end`]); the error says which cycle was off.
    pub stream_end: Result<StreamEnd, String>,
    /// The largest joint step from just before the kill to the new `start`, as a multiple
    /// of what the velocity limit allows (a drive count allowed on top).
    pub step_ratio: f64,
    /// From the restart seen to the new `start`: the truths, and the largest joint
    /// displacement over them (rad).
    pub quiet_truths: usize,
    pub quiet_motion: f64,
    /// The convergence after the new `start` (from when it was first sent).
    pub settled: Settled,
}

impl KillAndRestart {
    /// What every kill run must show: the stream ended as the driver's `[stream]` cycles
    /// say; no joint stepped beyond its velocity limit; at least `quiet_cycles` truths after
    /// the restart and no motion over them (two drive counts).
    pub fn check(&self, quiet_cycles: usize) -> Result<&StreamEnd, String> {
        let end = self.stream_end.as_ref()?;
        if self.step_ratio > 1.0 {
            return Err(format!("a joint stepped {:.2} × vmax·T", self.step_ratio));
        }
        if self.quiet_truths < quiet_cycles {
            return Err(format!(
                "only {} truths after the restart",
                self.quiet_truths
            ));
        }
        if self.quiet_motion > 2.0 * DRIVE_COUNT_RAD {
            return Err(format!("moved {:.2e} rad before start", self.quiet_motion));
        }
        Ok(end)
    }
}

/// `start` (the default law); once the arm moves (0.05 rad/s, ÷ the cell's `time_scale`),
/// SIGKILL of `victim`; waits for the joint driver to hold and then stop, for the launcher
/// to restart the victim, and then for `quiet_cycles` more cell cycles in which nothing may
/// move; then `start` again and the convergence to the start-up goal. `mark` is called just
/// before each [`KillEvent`].
pub fn kill_and_restart(
    cell: &Cell,
    victim: &str,
    quiet_cycles: usize,
    timeout: Duration,
    mut mark: impl FnMut(KillEvent),
) -> Result<KillAndRestart, HarnessError> {
    let goal = cell.settings().goal;
    let joints = cell.settings().joints.clone();
    let stale_cycles = u64::from(joints.stream.stale_cycles);
    let stop_cycles = stale_cycles + joints.cycles_for_ms(joints.stream.stop_after_ms);
    let max_velocity: Vec<f64> = joints.joints.iter().map(|j| j.max_velocity).collect();
    let started = Instant::now();
    cell.enable_and_start(&["start"], START_PATIENCE.max(timeout))?;
    cell.wait_for_motion(started, 0.05 / cell.settings().time_scale, timeout)?;
    let restarts_before = cell.restarts(victim).unwrap_or(0);
    mark(KillEvent::Kill);
    let killed = Instant::now();
    let old_pid = cell.kill(victim)?;
    let (holding, stopped) = cell.wait_for("Holding then Stopped", timeout, |r| {
        let states = r.states_since(killed);
        let holding = states
            .iter()
            .position(|s| s.stream == Some(JointStreamState::Holding))?;
        let stopped = states[holding..]
            .iter()
            .find(|s| s.stream == Some(JointStreamState::Stopped))?;
        Some((states[holding], *stopped))
    })?;
    let new_pid = cell.wait_for_restart(victim, old_pid, restarts_before, timeout)?;
    mark(KillEvent::Restarted);
    let restarted = Instant::now();
    cell.wait_cycles(quiet_cycles, timeout)?;
    mark(KillEvent::Start);
    let resumed = Instant::now();
    let (last_set_point, stream_end, step_ratio, quiet_truths, quiet_motion) = {
        let record = cell.record()?;
        let last_set_point = *record
            .setpoints
            .iter()
            .rev()
            .find(|s| s.received < holding.received)
            .ok_or_else(|| HarnessError::Recorder("no set point before Holding".into()))?;
        let states = record.states_between(killed, resumed);
        let around_kill = record.truths_between(killed - Duration::from_millis(300), resumed);
        let quiet = record.truths_between(restarted, resumed);
        (
            last_set_point,
            stream_end(states, stale_cycles, stop_cycles),
            largest_step_ratio(around_kill, &max_velocity, 2.0 * DRIVE_COUNT_RAD).0,
            quiet.len(),
            largest_displacement(quiet),
        )
    };
    cell.enable_and_start(&["start"], START_PATIENCE.max(timeout))?;
    let settled = cell.converge(&goal, resumed, timeout, "convergence after the restart")?;
    Ok(KillAndRestart {
        killed,
        new_pid,
        last_set_point,
        holding,
        stopped,
        stream_end,
        step_ratio,
        quiet_truths,
        quiet_motion,
        settled,
    })
}
