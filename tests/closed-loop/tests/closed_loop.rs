//! The simulated cell end to end, every process separate (`vservo up --sim` through the
//! launcher library), each test in its own namespace on its own user-space CAN bus. Judged
//! by the cell's ground truth (SIM_TRUTH: the drives' actual joints, the true object pose in
//! the camera) and the joint driver's states — never by the controller's own estimates.
//!
//! Needs the process binaries: `cargo build --workspace --bins` (or `--release`, then run the
//! tests with `--release` too). Figures are printed (`--nocapture`).

use std::time::{Duration, Instant};

use vservo_closed_loop_tests::analysis::{
    CONVERGED, DRIVE_COUNT_RAD as COUNT, commanded_speeds, retreat_cm, speed, stop_figures,
};
use vservo_closed_loop_tests::{Cell, CellSetup, monotonic_ns, scenarios};

/// The chapter's start view (the shipped cell).
const START: [f64; 6] = [0.0, 0.0, 30.0, 0.0, 0.0, 0.0];
/// Time-out for a convergence (the laws settle in a few seconds at gain 5).
const CONVERGE_TIMEOUT: Duration = Duration::from_secs(40);
/// Velocity noise of the truth's joints (rad/s): two counts per 10 ms period.
const VELOCITY_NOISE: f64 = 2.0 * COUNT / 0.01;

fn converge(cell: &Cell, goal: &[f64; 6], since: Instant, what: &str) -> Duration {
    cell.converge(goal, since, CONVERGE_TIMEOUT, what)
        .unwrap_or_else(|error| panic!("{error}"))
        .after
}

fn start_view_is(cell: &Cell, w0: &[f64; 6]) {
    let error = cell.start_view_error(w0).unwrap();
    assert!(error.within(&CONVERGED), "start view {error:?}");
}

fn converges_under(law: &str) {
    let cell = Cell::up(&CellSetup::named(&format!("converge-{law}"))).unwrap();
    start_view_is(&cell, &START);
    let run =
        scenarios::servo_under(&cell, law, CONVERGE_TIMEOUT).unwrap_or_else(|e| panic!("{e}"));
    let error = run.settled.final_error;
    println!(
        "{law}: settled within {:.1} mm / {:.1} mrad after {:.2} s; final true error {:.3} mm, {:.3} mrad",
        CONVERGED.translation_cm * 10.0,
        CONVERGED.rotation_rad * 1e3,
        run.settled.after.as_secs_f64(),
        error.translation_cm * 10.0,
        error.rotation_rad * 1e3
    );
    assert_eq!(cell.controller_state().unwrap(), "servoing");
    cell.stop().unwrap();
}

#[test]
fn pbvs_converges_to_the_general_motion_goal() {
    converges_under("pbvs");
}

#[test]
fn ibvs_converges_to_the_general_motion_goal() {
    converges_under("ibvs");
}

#[test]
fn hvs_converges_to_the_general_motion_goal() {
    converges_under("hvs");
}

#[test]
fn a_retarget_mid_run_converges_to_the_new_goal() {
    let cell = Cell::up(&CellSetup::named("retarget")).unwrap();
    let run = scenarios::retarget_mid_run(&cell, CONVERGE_TIMEOUT, || {})
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(
        !run.at_retarget.within(&CONVERGED),
        "already at the first goal: {:?}",
        run.at_retarget
    );
    println!(
        "retarget at {:.2} s (error to the first goal {:.2} cm, {:.3} rad): settled on the new goal after {:.2} s",
        run.retargeted.duration_since(run.started).as_secs_f64(),
        run.at_retarget.translation_cm,
        run.at_retarget.rotation_rad,
        run.settled.after.as_secs_f64()
    );
    cell.stop().unwrap();
}

#[test]
fn stop_brings_the_arm_to_rest_without_overshoot() {
    let cell = Cell::up(&CellSetup::named("stop")).unwrap();
    let accelerations = cell.settings().max_acceleration.clone();
    let since = Instant::now();
    cell.enable_and_start(&["start", "--law", "pbvs"], Duration::from_secs(10))
        .unwrap();
    // Stop while the arm moves fast.
    cell.wait_for_motion(since, 0.1, Duration::from_secs(10))
        .unwrap();
    let sent_ns = monotonic_ns();
    cell.ctl(&["stop"]).unwrap();
    // Accepted: the controller's ramp has begun by now.
    let accepted_ns = monotonic_ns();
    std::thread::sleep(Duration::from_millis(1500));
    assert_eq!(cell.controller_state().unwrap(), "idle");
    let record = cell.record().unwrap();
    // Reversal from the velocities when the command was sent; rest counted from when it
    // was accepted.
    let figures = stop_figures(record.truths_since(since), sent_ns, VELOCITY_NOISE).unwrap();
    let from_accept =
        stop_figures(record.truths_since(since), accepted_ns, VELOCITY_NOISE).unwrap();
    // The controller's ramp: it starts, somewhere between the command being sent and
    // accepted, from the increment of that moment (v = Δq/T, the largest in that window:
    // the arm may still accelerate until the controller sees the command); no joint
    // decelerates faster than its limit, so the ramp lasts at most max |v_i|/a_i (+ one
    // period, the ramp's last step) after the command was accepted. The arm is at rest
    // after the ramp plus two bus cycles (set point to the driver, driver to the drives)
    // and the drives' first-order lag (τ = servo_lag_s = 20 ms) decaying the velocity
    // below the noise: τ·ln(v/noise).
    let cycle_s = 0.01;
    let lag_s = 0.02;
    let setpoints = record.setpoints_since(since);
    let commanded = commanded_speeds(setpoints, sent_ns, accepted_ns, cycle_s);
    let ramp_bound_s = commanded
        .iter()
        .zip(&accelerations)
        .map(|(v, a)| v / a)
        .fold(0.0, f64::max)
        + cycle_s;
    let ramp_end_ns = setpoints
        .iter()
        .filter(|s| s.increments.iter().any(|d| *d != 0.0))
        .map(|s| s.publish_time_ns)
        .max()
        .unwrap_or(accepted_ns);
    let ramp_s = ramp_end_ns.saturating_sub(accepted_ns) as f64 * 1e-9;
    let fastest = commanded.iter().fold(0.0, |m: f64, v| m.max(*v));
    let lag_decay_s = lag_s * (fastest / VELOCITY_NOISE).max(1.0).ln();
    let bound = Duration::from_secs_f64(ramp_bound_s + 2.0 * cycle_s + lag_decay_s);
    println!(
        "stop: commanded up to {fastest:.3} rad/s, actual {:.3} rad/s (fastest joint); the stop command took {:.1} ms; ramp {:.0} ms (bound {:.0}); at rest {:.0} ms after it was accepted (bound {:.0} ms: ramp + 2 cycles + lag {:.0}); largest reversal {:.4} rad/s",
        speed(&figures.initial),
        (accepted_ns - sent_ns) as f64 * 1e-6,
        ramp_s * 1e3,
        ramp_bound_s * 1e3,
        from_accept
            .at_rest_after
            .map_or(f64::NAN, |d| d.as_secs_f64() * 1e3),
        bound.as_secs_f64() * 1e3,
        lag_decay_s * 1e3,
        figures.largest_reversal
    );
    assert!(
        ramp_s <= ramp_bound_s,
        "ramp {ramp_s:.3} s > {ramp_bound_s:.3} s"
    );
    assert!(
        figures.largest_reversal <= VELOCITY_NOISE,
        "overshoot: a joint reversed at {:.4} rad/s",
        figures.largest_reversal
    );
    let at_rest = from_accept
        .at_rest_after
        .expect("the arm never came to rest");
    assert!(at_rest <= bound, "at rest after {at_rest:?} > {bound:?}");
    drop(record);
    cell.stop().unwrap();
}

/// `scenarios::kill_and_restart` of `victim`: the joint driver holds, then stops, exactly
/// at its `[stream]` cycles, and on time; no joint steps beyond its velocity limit; nothing
/// moves after the restart until `start`; then the cell converges.
fn kill_while_servoing(victim: &str) {
    let cell = Cell::up(&CellSetup::named(&format!("kill-{victim}"))).unwrap();
    let joints = cell.settings().joints.clone();
    // Quiet for 1.5 s after the restart.
    let quiet_cycles = 150;
    let run = scenarios::kill_and_restart(&cell, victim, quiet_cycles, CONVERGE_TIMEOUT, |_| {})
        .unwrap_or_else(|e| panic!("{e}"));
    let end = run
        .check(quiet_cycles)
        .unwrap_or_else(|e| panic!("kill {victim}: {e}"));
    // On the processes' own clocks (CLOCK_MONOTONIC): the controller's publish time of the
    // last set point, the joint driver's sample time of its states. The driver drains its
    // set points at the top of a cycle and then waits for the cycle's deadline, so a set
    // point is taken one or two cycles after it was published, and whole cycles are counted
    // from there; its states are sampled when the cycle's TPDOs are in (within
    // tpdo_window_ms); 2 ms for scheduling jitter.
    let cycle = Duration::from_secs_f64(joints.cycle_s());
    let stale = cycle * joints.stream.stale_cycles;
    let stop_after = cycle * joints.cycles_for_ms(joints.stream.stop_after_ms) as u32;
    let pickup = cycle * 2;
    let jitter = Duration::from_millis(joints.timeouts.tpdo_window_ms + 2);
    let since_set_point =
        |ns: u64| Duration::from_nanos(ns.saturating_sub(run.last_set_point.publish_time_ns));
    let to_holding = since_set_point(run.holding.sample_time_ns);
    let to_stopped = since_set_point(run.stopped.sample_time_ns);
    println!(
        "kill {victim}: last set point {:.0} ms after the kill, applied in cycle {}; Holding in cycle {} after {:.0} ms, Stopped in cycle {} after {:.0} ms (configured {:.0} / {:.0} ms); largest step {:.2} × vmax·T; restarted as pid {}; motion before start {:.1e} rad over {} truths; converged {:.2} s after start",
        run.last_set_point
            .received
            .saturating_duration_since(run.killed)
            .as_secs_f64()
            * 1e3,
        end.applied_cycle,
        end.holding_cycle,
        to_holding.as_secs_f64() * 1e3,
        end.stopped_cycle,
        to_stopped.as_secs_f64() * 1e3,
        stale.as_secs_f64() * 1e3,
        (stale + stop_after).as_secs_f64() * 1e3,
        run.step_ratio,
        run.new_pid,
        run.quiet_motion,
        run.quiet_truths,
        run.settled.after.as_secs_f64()
    );
    assert!(
        to_holding + jitter >= stale && to_holding <= stale + pickup + jitter,
        "Holding after {to_holding:?}"
    );
    assert!(
        to_stopped + jitter >= stale + stop_after
            && to_stopped <= stale + stop_after + pickup + jitter,
        "Stopped after {to_stopped:?}"
    );
    assert!(!cell.has_ended());
    cell.stop().unwrap();
}

#[test]
fn killing_the_tracker_holds_stops_and_resumes_after_start() {
    kill_while_servoing("tracker");
}

#[test]
fn killing_the_controller_holds_stops_and_resumes_after_start() {
    kill_while_servoing("controller");
}

/// Runs the retreat case (π/4 about the optical axis from 35 cm) under `law`; the camera's
/// largest retreat (cm) and the settle time.
fn retreat_under(law: &str) -> (f64, Duration) {
    let start = [0.0, 0.0, 35.0, 0.0, 0.0, 0.0];
    let goal = [0.0, 0.0, 35.0, std::f64::consts::FRAC_PI_4, 0.0, 0.0];
    let name = format!("retreat-{law}");
    let cell = Cell::up(&CellSetup {
        name: &name,
        start_object_in_camera: Some(start),
        goal: Some(goal),
        ..CellSetup::named(&name)
    })
    .unwrap();
    start_view_is(&cell, &start);
    let since = Instant::now();
    cell.enable_and_start(&["start", "--law", law], Duration::from_secs(10))
        .unwrap();
    let settled = converge(&cell, &goal, since, &format!("{law} retreat case"));
    let retreat = retreat_cm(cell.record().unwrap().truths_since(since), goal[2]);
    println!(
        "retreat case, {law}: camera retreat {retreat:.3} cm, settled after {:.2} s",
        settled.as_secs_f64()
    );
    cell.stop().unwrap();
    (retreat, settled)
}

#[test]
fn ibvs_retreats_along_the_optical_axis_in_the_retreat_case() {
    let (ibvs, _) = retreat_under("ibvs");
    let (pbvs, _) = retreat_under("pbvs");
    let (hvs, _) = retreat_under("hvs");
    println!("retreat (cm): ibvs {ibvs:.3}, pbvs {pbvs:.3}, hvs {hvs:.3}");
    assert!(
        ibvs > 2.0 * pbvs.max(hvs) && ibvs > 0.5,
        "ibvs {ibvs:.3} cm, pbvs {pbvs:.3}, hvs {hvs:.3}"
    );
}
