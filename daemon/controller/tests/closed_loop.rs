//! The controller closes the loop on a kinematic A465 (servo lag, perfect tracker): from the
//! chapter's start pose to the seed general-motion goal under PBVS, IBVS and HVS, within the
//! velocity and acceleration limits on every frame, and a retarget mid-run switches goal
//! without an acceleration step.

mod common;

use common::{Cell, SEED_GOAL, assert_within_limits, request, shipped_config};
use vservo_controller::{Command, Controller, GoalRequest};
use vservo_math::servo::LawKind;
use vservo_messages::{ControllerState, OperatorCommand};

/// Frames to converge: 4 s at 100 Hz.
const STEPS: usize = 400;

fn converge(law: LawKind) -> (f64, f64, usize) {
    let config = shipped_config();
    let mut controller = Controller::new(config.clone());
    controller.start();
    let mut cell = Cell::at_start(&config);
    // One frame so the controller has inputs, then start.
    cell.cycle(&mut controller);
    controller
        .command(Command::Start(Some(law)), cell.now_ns)
        .expect("start accepted");
    assert_eq!(controller.state(), ControllerState::Servoing);
    let mut previous = [0.0; 6];
    let mut settled_at = None;
    for k in 0..STEPS {
        let setpoint = cell.cycle(&mut controller);
        assert_within_limits(&config, &previous, &setpoint.increments);
        previous = setpoint.increments;
        let (t, r) = cell.error(&SEED_GOAL);
        if t < 0.05 && r < 0.002 {
            settled_at.get_or_insert(k);
        } else {
            settled_at = None;
        }
    }
    assert_eq!(
        controller.state(),
        ControllerState::Servoing,
        "{}",
        controller.last_reason()
    );
    let (t, r) = cell.error(&SEED_GOAL);
    (t, r, settled_at.unwrap_or(STEPS))
}

#[test]
fn pbvs_converges_on_the_seed_goal() {
    let (t, r, settled) = converge(LawKind::Pbvs);
    println!("pbvs: {t:.2e} cm, {r:.2e} rad, settled after {settled} frames");
    assert!(t < 0.01 && r < 1e-3, "{t} cm {r} rad");
}

#[test]
fn ibvs_converges_on_the_seed_goal() {
    let (t, r, settled) = converge(LawKind::Ibvs);
    println!("ibvs: {t:.2e} cm, {r:.2e} rad, settled after {settled} frames");
    assert!(t < 0.01 && r < 1e-3, "{t} cm {r} rad");
}

#[test]
fn hvs_converges_on_the_seed_goal() {
    let (t, r, settled) = converge(LawKind::Hvs);
    println!("hvs: {t:.2e} cm, {r:.2e} rad, settled after {settled} frames");
    assert!(t < 0.01 && r < 1e-3, "{t} cm {r} rad");
}

#[test]
fn a_retarget_while_servoing_switches_goal_within_the_acceleration_limit() {
    let config = shipped_config();
    let mut controller = Controller::new(config.clone());
    controller.start();
    let mut cell = Cell::at_start(&config);
    cell.cycle(&mut controller);
    controller
        .command(Command::Start(None), cell.now_ns)
        .unwrap();
    let mut previous = [0.0; 6];
    for _ in 0..60 {
        let s = cell.cycle(&mut controller);
        previous = s.increments;
    }
    let second = [-1.0, 1.0, 32.0, 0.2, -0.1, 0.3];
    controller
        .command(Command::Retarget(GoalRequest::Pose(second)), cell.now_ns)
        .expect("a reachable, visible goal is accepted");
    for _ in 0..STEPS {
        let s = cell.cycle(&mut controller);
        assert_within_limits(&config, &previous, &s.increments);
        previous = s.increments;
    }
    let (t, r) = cell.error(&second);
    assert!(t < 0.01 && r < 1e-3, "{t} cm {r} rad");
    let response = controller.handle_request(&request(OperatorCommand::Status), cell.now_ns);
    assert_eq!(response.accepted, 1);
    assert!((response.status.goal_pose[2] - 32.0).abs() < 1e-9);
    assert!(response.status.feature_error_norm < 0.5);
    assert!((response.status.loop_rate_hz - 100.0).abs() < 0.5);
    assert_eq!(response.status.latency[0].p50_ns, 100_000);
    assert_eq!(response.status.latency[1].p50_ns, 400_000);
}

#[test]
fn a_camera_off_the_flange_still_converges() {
    // Camera 6 cm along the flange's z, shifted and tilted: the hand-eye transform turns
    // the law's camera screw into the flange's.
    let mut config = shipped_config();
    config.hand_eye = vservo_math::pose::isometry_from_pose_vector(&nalgebra::Vector6::new(
        1.5, -1.0, 6.0, 0.2, -0.1, 0.15,
    ));
    let mut controller = Controller::new(config.clone());
    controller.start();
    let mut cell = Cell::at_start(&config);
    cell.cycle(&mut controller);
    controller
        .command(Command::Start(None), cell.now_ns)
        .unwrap();
    for _ in 0..STEPS {
        cell.cycle(&mut controller);
    }
    let (t, r) = cell.error(&SEED_GOAL);
    assert!(t < 0.01 && r < 1e-3, "{t} cm {r} rad");
}

#[test]
fn the_published_camera_screw_is_the_motion_the_increments_make() {
    // A lag-free arm follows each set point within the period: the camera's displacement
    // over one frame must match the published screw × T (to first order).
    let mut config = shipped_config();
    config.arm = config.arm.with_lag(vservo_math::robot::JointLag::NONE);
    config.hand_eye = vservo_math::pose::isometry_from_pose_vector(&nalgebra::Vector6::new(
        1.5, -1.0, 6.0, 0.2, -0.1, 0.15,
    ));
    let mut controller = Controller::new(config.clone());
    controller.start();
    let mut cell = Cell::at_start(&config);
    cell.cycle(&mut controller);
    controller
        .command(Command::Start(None), cell.now_ns)
        .unwrap();
    for k in 0..80 {
        let camera_before = config.arm.forward_kinematics(&cell.q) * config.hand_eye;
        controller.observe_joints(&cell.joint_state());
        let (f, p) = cell.frame();
        let output = *controller.step(&f, &p, cell.now_ns);
        cell.apply(&output.setpoint);
        let camera_after = config.arm.forward_kinematics(&cell.q) * config.hand_eye;
        let moved = camera_before.inverse() * camera_after;
        let screw = nalgebra::Vector6::from(output.camera_velocity.screw) * config.period_s;
        let predicted = vservo_math::pose::exp_twist(&screw, 1.0);
        let dt = (moved.translation.vector - predicted.translation.vector).norm();
        let dr = moved.rotation.angle_to(&predicted.rotation);
        let size = screw.norm();
        assert!(
            dt <= 0.02 * size + 1e-9 && dr <= 0.02 * size + 1e-9,
            "frame {k}: {dt} cm, {dr} rad off for a displacement of {size}"
        );
    }
}
