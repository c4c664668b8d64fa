//! Each safety path of the controller on the kinematic A465: velocity scaling keeps the
//! direction, the position margin is never entered, the singularity slows down and halts,
//! lost features / large covariance / stale inputs bring a controlled stop within the
//! acceleration limit, unreachable and out-of-view retargets are refused, and the states
//! change only by command or safety reason.

mod common;

use common::{
    Cell, JOINTS_START, SEED_GOAL, assert_within_limits, joints, request, shipped_config,
};
use nalgebra::Vector6;
use vservo_controller::{
    Command, Controller, ControllerConfig, GoalRefusal, GoalRequest, InputsProblem, JointsProblem,
    Reason, Refusal, RequestError, SessionProblem, text,
};
use vservo_math::pose::isometry_from_pose_vector;
use vservo_math::robot::{
    camera_screw_to_end_effector, conditioning, end_effector_screw_to_base, scale_linear_rows,
};
use vservo_math::servo::{Estimate, Goal, LawKind, ServoTask};
use vservo_messages::{
    ControllerState, DrivesMode, GoalKind, JointState, JointStreamState, OperatorCommand,
    OperatorRequest, TrackingState,
};

fn started(config: &ControllerConfig, cell: &mut Cell) -> Controller {
    let mut controller = Controller::new(config.clone());
    controller.start();
    cell.cycle(&mut controller);
    controller
        .command(Command::Start(None), cell.now_ns)
        .expect("start accepted");
    controller
}

/// Runs frames until the controller is at rest in `state`, checking the limits on each.
fn run_until_rest(
    controller: &mut Controller,
    cell: &mut Cell,
    previous: &mut [f64; 6],
    state: ControllerState,
) -> usize {
    for k in 0..500 {
        let s = cell.cycle(controller);
        assert_within_limits(&cell.config, previous, &s.increments);
        *previous = s.increments;
        if controller.state() == state && s.increments.iter().all(|v| *v == 0.0) {
            return k;
        }
    }
    panic!("not at rest in {state:?}: {:?}", controller.state());
}

fn moving(controller: &mut Controller, cell: &mut Cell, frames: usize) -> [f64; 6] {
    let mut previous = [0.0; 6];
    for _ in 0..frames {
        previous = cell.cycle(controller).increments;
    }
    assert!(previous.iter().any(|v| v.abs() > 1e-4), "the arm is moving");
    previous
}

#[test]
fn the_shipped_start_pose_is_well_conditioned() {
    let config = shipped_config();
    let j = config.arm.jacobian(&joints(&JOINTS_START));
    let c = conditioning(
        &scale_linear_rows(&j, config.safety.characteristic_length_cm),
        6,
    );
    println!(
        "condition number at the start pose: {:.1}",
        c.condition_number
    );
    assert!(c.condition_number < config.safety.singularity_slowdown);
}

#[test]
fn velocity_scaling_keeps_the_direction_of_the_increment() {
    let mut config = shipped_config();
    config.safety.velocity_scale = 0.02;
    // High acceleration so the velocity limit is the one that acts.
    config.max_acceleration *= 1000.0;
    let mut cell = Cell::at_start(&config);
    let mut controller = started(&config, &mut cell);
    controller.observe_joints(&cell.joint_state());
    let (features, pose) = cell.frame();
    let dq = controller
        .step(&features, &pose, cell.now_ns)
        .setpoint
        .increments;
    let report = *controller.safety_report();
    assert!(report.velocity_factor < 0.5, "{report:?}");

    // The unlimited increment for the same law screw.
    let model = config.model();
    let goal = Goal::from_pose(isometry_from_pose_vector(&Vector6::from(SEED_GOAL)), model);
    let mut task = ServoTask::new(LawKind::Pbvs, &config.laws, goal, model);
    let estimate = Estimate {
        pose: cell.truth(),
        object_velocity: Vector6::zeros(),
        object_velocity_sigma: config.object_velocity_sigma,
    };
    let screw = task
        .compute(&estimate, &vservo_math::ImagePoints::empty(5))
        .unwrap();
    let q = cell.q;
    let (t_be, j) = config.arm.forward_kinematics_and_jacobian(&q);
    let screw_b = end_effector_screw_to_base(
        &t_be.rotation,
        &camera_screw_to_end_effector(&config.hand_eye, &screw),
    );
    let unlimited = vservo_math::robot::damped_least_squares(
        &j,
        6,
        &(screw_b * config.period_s),
        config.arm.damping(),
    )
    .unwrap()
    .dq;
    let limited = joints(&dq);
    let cosine = limited.dot(&unlimited) / (limited.norm() * unlimited.norm());
    assert!(cosine > 1.0 - 1e-12, "direction changed: cos = {cosine}");
    assert!((limited.norm() / unlimited.norm() - report.velocity_factor).abs() < 1e-9);
    // And the limiting joint is exactly at its limit.
    let vmax = config.arm.limits().max_velocity() * config.safety.velocity_scale * config.period_s;
    let at_limit = (0..6).any(|i| (dq[i].abs() - vmax[i]).abs() < 1e-12);
    assert!(at_limit);
}

#[test]
fn no_increment_enters_the_position_margin() {
    let mut config = shipped_config();
    let margin = config.safety.position_margin_rad;
    let upper = config.arm.limits().upper()[0];
    let mut q0 = JOINTS_START;
    q0[0] = upper - margin - 0.01;
    let mut cell = Cell::new(&config, &q0, [0.0, 0.0, 30.0, 0.0, 0.0, 0.0]);
    // A retarget there is refused (its joints lie in the margin) …
    let mut controller = started(&config, &mut cell);
    let goal = [0.0, 6.0, 30.0, 0.0, 0.0, 0.0];
    let refusal = controller
        .command(Command::Retarget(GoalRequest::Pose(goal)), cell.now_ns)
        .unwrap_err();
    assert!(
        matches!(refusal, Refusal::Goal(GoalRefusal::JointOutOfRange { .. })),
        "{refusal}"
    );
    // … so take it as the configured goal (not checked) and servo towards it.
    config.goal_pose = isometry_from_pose_vector(&Vector6::from(goal));
    let mut controller = started(&config, &mut cell);
    let mut previous = [0.0; 6];
    let mut limited = false;
    for _ in 0..300 {
        let s = cell.cycle(&mut controller);
        assert_within_limits(&config, &previous, &s.increments);
        previous = s.increments;
        limited |= controller.safety_report().margin_factor < 1.0;
        let q = controller.commanded_joints();
        for i in 0..6 {
            let l = config.arm.limits().get(i).unwrap();
            assert!(
                q[i] <= l.upper - margin + 1e-12 && q[i] >= l.lower + margin - 1e-12,
                "joint {i} entered the margin: {}",
                q[i]
            );
        }
    }
    assert!(limited, "the margin scaled the increments");
    let q = controller.commanded_joints();
    assert!(
        (q[0] - (upper - margin)).abs() < 1e-3,
        "the waist rests at the margin: {}",
        q[0]
    );
}

/// A wrist-pitch angle whose scaled condition number is `target`, between the start pose and
/// the wrist singularity (found by a scan of the joint's range).
fn wrist_pitch_for_condition(config: &ControllerConfig, target: f64) -> f64 {
    let condition = |q5: f64| {
        let mut q = JOINTS_START;
        q[4] = q5;
        let j = config.arm.jacobian(&joints(&q));
        conditioning(
            &scale_linear_rows(&j, config.safety.characteristic_length_cm),
            6,
        )
        .condition_number
    };
    let limit = config.arm.limits().get(4).unwrap();
    let singular = (0..=2000)
        .map(|k| limit.lower + (limit.upper - limit.lower) * k as f64 / 2000.0)
        .max_by(|a, b| condition(*a).total_cmp(&condition(*b)))
        .unwrap();
    println!(
        "wrist singularity near q5 = {singular:.3} (condition {:.0})",
        condition(singular)
    );
    let (mut near, mut far) = (singular, JOINTS_START[4]);
    for _ in 0..100 {
        let mid = 0.5 * (near + far);
        if condition(mid) > target {
            near = mid;
        } else {
            far = mid;
        }
    }
    0.5 * (near + far)
}

#[test]
fn near_a_singularity_the_motion_slows_down_and_at_it_the_controller_stops() {
    let config = shipped_config();
    let (slow, halt) = (
        config.safety.singularity_slowdown,
        config.safety.singularity_halt,
    );
    let q5 = wrist_pitch_for_condition(&config, 0.5 * (slow + halt));
    let mut q0 = JOINTS_START;
    q0[4] = q5;
    let mut cell = Cell::new(&config, &q0, [0.0, 0.0, 30.0, 0.0, 0.0, 0.0]);
    let mut controller = started(&config, &mut cell);
    cell.cycle(&mut controller);
    let report = *controller.safety_report();
    assert!(
        (report.singularity_factor - 0.5).abs() < 0.01,
        "halfway between the thresholds: {report:?}"
    );

    let q5 = wrist_pitch_for_condition(&config, halt * 1.5);
    let mut q0 = JOINTS_START;
    q0[4] = q5;
    let mut cell = Cell::new(&config, &q0, [0.0, 0.0, 30.0, 0.0, 0.0, 0.0]);
    let mut controller = started(&config, &mut cell);
    let s = cell.cycle(&mut controller);
    assert_eq!(
        controller.state(),
        ControllerState::Holding,
        "nothing moved yet: at rest"
    );
    assert!(s.increments.iter().all(|v| *v == 0.0));
    assert!(
        matches!(controller.last_reason(), Reason::Singularity { .. }),
        "{}",
        controller.last_reason()
    );
}

#[test]
fn lost_features_bring_a_controlled_stop_within_the_acceleration_limit() {
    let config = shipped_config();
    for case in 0..3 {
        let mut cell = Cell::at_start(&config);
        let mut controller = started(&config, &mut cell);
        let mut previous = moving(&mut controller, &mut cell, 15);
        match case {
            0 => cell.tracking_state = TrackingState::Lost,
            1 => {
                cell.hidden[0] = true;
                cell.hidden[3] = true;
            }
            _ => cell.position_sigma_cm = 2.0,
        }
        let frames = run_until_rest(
            &mut controller,
            &mut cell,
            &mut previous,
            ControllerState::Holding,
        );
        let reason = controller.last_reason();
        println!("case {case}: at rest after {frames} frames ({reason})");
        assert!(frames > 1, "decelerated over several frames, not at once");
        let expected = match (case, reason) {
            (0, Reason::Inputs(InputsProblem::NotTracking(_))) => true,
            (1, Reason::Inputs(InputsProblem::TooFewFeatures { valid, needed })) => {
                valid < needed && needed == config.safety.min_features
            }
            (2, Reason::Inputs(InputsProblem::PositionUncertain(sigma))) => {
                sigma > config.safety.max_position_sigma_cm
            }
            _ => false,
        };
        assert!(expected, "case {case}: {reason:?}");
        // Holding stays holding when the features return: only the operator resumes.
        cell.tracking_state = TrackingState::Tracking;
        cell.hidden = [false; 8];
        cell.position_sigma_cm = 0.01;
        cell.cycle(&mut controller);
        assert_eq!(controller.state(), ControllerState::Holding);
        controller
            .command(Command::Start(None), cell.now_ns)
            .unwrap();
        cell.cycle(&mut controller);
        assert_eq!(controller.state(), ControllerState::Servoing);
    }
}

#[test]
fn stale_inputs_bring_a_controlled_stop() {
    let config = shipped_config();
    // No frames: the tick detects it after stale_periods and ramps down on the timer.
    let mut cell = Cell::at_start(&config);
    let mut controller = started(&config, &mut cell);
    let mut previous = moving(&mut controller, &mut cell, 15);
    // While servoing, the wait ends when the newest frame turns stale.
    let frame_time = cell.now_ns - cell.period_ns();
    let deadline = frame_time + config.stale_timeout().as_nanos() as u64;
    assert_eq!(
        controller.wait_timeout(cell.now_ns).as_nanos() as u64,
        deadline + 1 - cell.now_ns
    );
    let mut ticks = 0;
    loop {
        cell.advance();
        ticks += 1;
        assert!(ticks < 300);
        if let Some(output) = controller.tick(cell.now_ns) {
            let s = output.setpoint;
            assert_within_limits(&config, &previous, &s.increments);
            previous = s.increments;
            cell.goal += joints(&s.increments);
        }
        if controller.state() == ControllerState::Holding {
            break;
        }
    }
    assert!(
        matches!(controller.last_reason(), Reason::StaleInputs { no_frame_for_ms } if no_frame_for_ms > 0.0),
        "{}",
        controller.last_reason()
    );
    assert_eq!(
        controller.wait_timeout(cell.now_ns),
        config.stale_timeout(),
        "holding sleeps until the stale deadline"
    );
    assert!(ticks as u32 > config.stale_periods);
    assert!(previous.iter().all(|v| *v == 0.0));

    // Frames, but the joint states stop.
    let mut cell = Cell::at_start(&config);
    let mut controller = started(&config, &mut cell);
    let mut previous = moving(&mut controller, &mut cell, 15);
    let frozen = cell.joint_state();
    for _ in 0..200 {
        controller.observe_joints(&frozen);
        let (f, p) = cell.frame();
        let s = controller.step(&f, &p, cell.now_ns).setpoint;
        assert_within_limits(&config, &previous, &s.increments);
        previous = s.increments;
        cell.apply(&s);
        if controller.state() == ControllerState::Holding {
            break;
        }
    }
    assert_eq!(controller.state(), ControllerState::Holding);
    assert!(
        matches!(
            controller.last_reason(),
            Reason::Joints(JointsProblem::Stale { .. })
        ),
        "{}",
        controller.last_reason()
    );
}

/// A pose retarget, refused: the refusal, whose text (cut to fit) the operator's answer is.
fn retarget(controller: &mut Controller, cell: &Cell, pose: [f64; 6]) -> Refusal {
    let request = OperatorRequest {
        command: OperatorCommand::Retarget as u32,
        goal_kind: GoalKind::Pose as u32,
        goal_pose: pose,
        ..OperatorRequest::default()
    };
    let command = Command::from_request(&request).expect("a retarget");
    let refusal = controller
        .command(command, cell.now_ns)
        .expect_err("refused");
    let response = controller.handle_request(&request, cell.now_ns);
    assert_eq!(response.accepted, 0);
    assert_eq!(
        response.reason.as_str(),
        text(format_args!("{refusal}")).as_str()
    );
    refusal
}

#[test]
fn unreachable_and_out_of_view_retargets_are_refused_with_the_reason() {
    let config = shipped_config();
    let mut cell = Cell::at_start(&config);
    let mut controller = Controller::new(config.clone());
    controller.start();
    cell.cycle(&mut controller);
    let before = *controller.goal();

    // 3 m above the object: in view, far beyond the arm's reach.
    let refusal = retarget(&mut controller, &cell, [0.0, 0.0, 300.0, 0.0, 0.0, 0.0]);
    assert!(
        matches!(
            refusal,
            Refusal::Goal(GoalRefusal::Unreachable(_) | GoalRefusal::JointOutOfRange { .. })
        ),
        "{refusal}"
    );
    // Object 30 cm to the side at 35 cm: outside the image.
    let refusal = retarget(&mut controller, &cell, [30.0, 0.0, 35.0, 0.0, 0.0, 0.0]);
    assert!(
        matches!(refusal, Refusal::Goal(GoalRefusal::OutOfView { .. })),
        "{refusal}"
    );
    // Behind the camera.
    let refusal = retarget(&mut controller, &cell, [0.0, 0.0, -20.0, 0.0, 0.0, 0.0]);
    assert!(
        matches!(
            refusal,
            Refusal::Goal(GoalRefusal::BehindCamera { feature: 0 })
        ),
        "{refusal}"
    );
    assert_eq!(
        *controller.goal(),
        before,
        "a refused retarget changes nothing"
    );

    // Features: the seed goal's pixels are accepted (and give back the seed pose) …
    let goal = Goal::from_pose(
        isometry_from_pose_vector(&Vector6::from(SEED_GOAL)),
        config.model(),
    );
    let mut request = OperatorRequest {
        command: OperatorCommand::Retarget as u32,
        goal_kind: GoalKind::Features as u32,
        goal_feature_count: 5,
        ..OperatorRequest::default()
    };
    for j in 0..5 {
        let uv = config
            .camera
            .pixel_from_normalised(&goal.features.points[j]);
        request.goal_features[j] = [uv.x, uv.y];
    }
    let response = controller.handle_request(&request, cell.now_ns);
    assert_eq!(response.accepted, 1, "{}", response.reason.as_str());
    assert!((controller.goal().pose.translation.vector.z - 35.0).abs() < 1e-6);
    assert_eq!(response.status.goal_kind, GoalKind::Features as u32);
    // … pixels off the image are not.
    request.goal_features[2] = [700.0, 10.0];
    let response = controller.handle_request(&request, cell.now_ns);
    assert_eq!(response.accepted, 0);
    let refusal = controller
        .command(Command::from_request(&request).unwrap(), cell.now_ns)
        .unwrap_err();
    assert!(
        matches!(
            refusal,
            Refusal::Goal(GoalRefusal::GoalFeatureOutOfView { feature: 2, .. })
        ),
        "{refusal}"
    );
    assert_eq!(
        response.reason.as_str(),
        text(format_args!("{refusal}")).as_str()
    );

    // Teach: the current view becomes the goal.
    let teach = OperatorRequest {
        command: OperatorCommand::Retarget as u32,
        goal_kind: GoalKind::Teach as u32,
        ..OperatorRequest::default()
    };
    let response = controller.handle_request(&teach, cell.now_ns);
    assert_eq!(response.accepted, 1);
    assert!((controller.goal().pose.translation.vector.z - 30.0).abs() < 1e-9);
    assert_eq!(response.status.goal_kind, GoalKind::Teach as u32);
    cell.cycle(&mut controller);
    let status = controller.handle_request(&common::request(OperatorCommand::Status), cell.now_ns);
    assert!(
        status.status.feature_error_norm < 1e-6,
        "{}",
        status.status.feature_error_norm
    );
}

#[test]
fn states_change_only_by_command_or_safety_reason() {
    let config = shipped_config();
    let mut controller = Controller::new(config.clone());
    controller.start();
    let mut cell = Cell::at_start(&config);
    // No inputs yet: start refused.
    let response = controller.handle_request(&request(OperatorCommand::Start), cell.now_ns);
    assert_eq!(response.accepted, 0);
    assert_eq!(
        response.reason.as_str(),
        Refusal::Joints(JointsProblem::NoJointState).to_string()
    );
    assert_eq!(response.reason.as_str(), "no joint state received");
    assert_eq!(response.status.state, ControllerState::Idle as u32);
    // Unknown command and law codes.
    let bad = OperatorRequest {
        command: 99,
        ..OperatorRequest::default()
    };
    assert_eq!(controller.handle_request(&bad, cell.now_ns).accepted, 0);
    assert_eq!(
        Command::from_request(&bad),
        Err(RequestError::UnknownCommand(99))
    );
    let bad_law = OperatorRequest {
        command: OperatorCommand::Start as u32,
        law: 7,
        ..OperatorRequest::default()
    };
    assert_eq!(
        Command::from_request(&bad_law),
        Err(RequestError::UnknownLaw(7))
    );
    assert_eq!(
        controller
            .handle_request(&bad_law, cell.now_ns)
            .reason
            .as_str(),
        "unknown law code 7"
    );

    // Idle publishes zero increments on every frame.
    for _ in 0..5 {
        let s = cell.cycle(&mut controller);
        assert!(s.increments.iter().all(|v| *v == 0.0));
        assert_eq!(controller.state(), ControllerState::Idle);
    }
    let start_ibvs = OperatorRequest {
        command: OperatorCommand::Start as u32,
        law: 2,
        ..OperatorRequest::default()
    };
    let response = controller.handle_request(&start_ibvs, cell.now_ns);
    assert_eq!(response.accepted, 1, "{}", response.reason.as_str());
    assert_eq!(response.status.state, ControllerState::Servoing as u32);
    assert_eq!(response.status.law, 2);
    let mut previous = moving(&mut controller, &mut cell, 15);

    // Operator stop: decelerates, ends in Idle.
    controller.command(Command::Stop, cell.now_ns).unwrap();
    assert_eq!(controller.state(), ControllerState::Stopping);
    let response = controller.handle_request(&request(OperatorCommand::Start), cell.now_ns);
    assert_eq!(response.accepted, 0, "no start while stopping");
    assert_eq!(response.reason.as_str(), Refusal::StillStopping.to_string());
    run_until_rest(
        &mut controller,
        &mut cell,
        &mut previous,
        ControllerState::Idle,
    );
    assert_eq!(controller.last_reason(), Reason::OperatorStop);

    // Fault (a drive reports a fault): ramps down, start refused until fault-reset.
    controller
        .command(Command::Start(None), cell.now_ns)
        .unwrap();
    let mut previous = moving(&mut controller, &mut cell, 15);
    let mut state = cell.joint_state();
    state.fault_bits[2] = 0x10;
    controller.observe_joints(&state);
    let (f, p) = cell.frame();
    let s = controller.step(&f, &p, cell.now_ns).setpoint;
    assert_eq!(controller.state(), ControllerState::Fault);
    assert_eq!(
        controller.last_reason(),
        Reason::DriveFault {
            drive: 3,
            bits: 0x10
        }
    );
    assert_within_limits(&config, &previous, &s.increments);
    previous = s.increments;
    cell.apply(&s);
    assert_eq!(
        controller.command(Command::FaultReset, cell.now_ns),
        Err(Refusal::StillDecelerating)
    );
    run_until_rest(
        &mut controller,
        &mut cell,
        &mut previous,
        ControllerState::Fault,
    );
    assert_eq!(
        controller.command(Command::Start(None), cell.now_ns),
        Err(Refusal::InFault(Reason::DriveFault {
            drive: 3,
            bits: 0x10
        }))
    );
    controller
        .command(Command::FaultReset, cell.now_ns)
        .unwrap();
    assert_eq!(controller.state(), ControllerState::Idle);
    controller
        .command(Command::Start(Some(LawKind::Hvs)), cell.now_ns)
        .unwrap();
    assert_eq!(controller.law(), LawKind::Hvs);
    assert_eq!(controller.state(), ControllerState::Servoing);
}

/// A joint driver restarted while the controller servos (faster than the stale-state
/// time-out) refuses the running session and reports `waiting`: the controller holds instead
/// of streaming into the void, and the operator's next `start` opens a session the new
/// driver follows.
#[test]
fn a_driver_that_no_longer_follows_the_session_makes_the_controller_hold_until_start() {
    let config = shipped_config();
    let mut cell = Cell::at_start(&config);
    let mut controller = started(&config, &mut cell);
    let mut previous = moving(&mut controller, &mut cell, 15);
    let first_session = controller.output().setpoint.session;
    // Fresh joint states, but the restarted driver waits for a session and applies nothing.
    let (mut frames, mut servoing_frames) = (0, 0);
    while controller.state() != ControllerState::Holding {
        if controller.state() == ControllerState::Servoing {
            servoing_frames += 1;
        }
        let mut waiting = cell.joint_state();
        waiting.stream_state = JointStreamState::Waiting as u32;
        controller.observe_joints(&waiting);
        let (f, p) = cell.frame();
        let s = controller.step(&f, &p, cell.now_ns).setpoint;
        assert_within_limits(&config, &previous, &s.increments);
        previous = s.increments;
        cell.advance();
        frames += 1;
        assert!(frames < 500, "not holding: {:?}", controller.state());
    }
    assert_eq!(
        controller.last_reason(),
        Reason::Session(SessionProblem::NotFollowed)
    );
    // The session is older than the stale time-out: the first such state is enough.
    assert_eq!(servoing_frames, 1);
    // The operator's start: a new session.
    let mut cell_at_rest = cell.joint_state();
    cell_at_rest.stream_state = JointStreamState::Waiting as u32;
    controller.observe_joints(&cell_at_rest);
    controller
        .command(Command::Start(None), cell.now_ns)
        .expect("start accepted");
    assert_eq!(controller.state(), ControllerState::Servoing);
    let (f, p) = cell.frame();
    let s = controller.step(&f, &p, cell.now_ns).setpoint;
    assert_ne!(s.session, first_session);
    assert_eq!(s.session_start_ns, cell.now_ns);
    // Right after `start` a driver still waiting (it has not taken a set point of the new
    // session yet) is no problem within the stale time-out.
    cell.apply(&s);
    for _ in 1..config.stale_periods {
        let mut waiting = cell.joint_state();
        waiting.stream_state = JointStreamState::Waiting as u32;
        controller.observe_joints(&waiting);
        let (f, p) = cell.frame();
        let s = controller.step(&f, &p, cell.now_ns).setpoint;
        cell.apply(&s);
        assert_eq!(controller.state(), ControllerState::Servoing);
    }
    for _ in 0..20 {
        cell.cycle(&mut controller);
        assert_eq!(controller.state(), ControllerState::Servoing);
    }
}

#[test]
fn start_needs_enabled_drives_and_a_drive_fault_makes_the_controller_hold() {
    let config = shipped_config();
    let mut cell = Cell::at_start(&config);
    let mut controller = Controller::new(config.clone());
    controller.start();
    let with_drives = |cell: &Cell, mode: DrivesMode| JointState {
        drives_mode: mode as u32,
        ..cell.joint_state()
    };
    for _ in 0..3 {
        controller.observe_joints(&with_drives(&cell, DrivesMode::Standby));
        let (f, p) = cell.frame();
        controller.step(&f, &p, cell.now_ns);
        cell.advance();
    }
    // Standing by (brought up, not enabled): the operator enables first, never the controller.
    let response = controller.handle_request(&request(OperatorCommand::Start), cell.now_ns);
    assert_eq!(response.accepted, 0);
    assert_eq!(
        response.reason.as_str(),
        "drives switched on, not enabled: vservoctl enable first"
    );
    assert_eq!(controller.state(), ControllerState::Idle);

    // Enabled: start, and servoing moves the arm.
    controller.observe_joints(&with_drives(&cell, DrivesMode::Operational));
    let response = controller.handle_request(&request(OperatorCommand::Start), cell.now_ns);
    assert_eq!(response.accepted, 1, "{}", response.reason.as_str());
    let mut previous = moving(&mut controller, &mut cell, 10);

    // A drive fault latches in the joint driver: the controller holds at once, the reason
    // names what the operator must do.
    controller.observe_joints(&with_drives(&cell, DrivesMode::Fault));
    let (f, p) = cell.frame();
    let s = controller.step(&f, &p, cell.now_ns).setpoint;
    assert_within_limits(&config, &previous, &s.increments);
    previous = s.increments;
    cell.apply(&s);
    assert_eq!(
        controller.last_reason(),
        Reason::Session(SessionProblem::DrivesNotOperational {
            mode: "fault latched"
        })
    );
    assert!(matches!(
        controller.state(),
        ControllerState::Holding | ControllerState::Stopping
    ));
    run_until_rest(
        &mut controller,
        &mut cell,
        &mut previous,
        ControllerState::Holding,
    );
}
