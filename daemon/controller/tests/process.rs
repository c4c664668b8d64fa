//! The `vservo-controller` process over iceoryx2 with the tracker and the joint driver faked
//! here (unique namespace): it answers status, publishes one set point and one camera screw
//! per frame with the frame's stamp, servos the kinematic arm closed through the messages
//! after `start`, and exits 0 on SIGTERM.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{Cell, SEED_GOAL, request, shipped_config};
use vservo_controller::Reason;
use vservo_messages::{
    CameraVelocity, ControllerState, JointSetpoint, OperatorCommand, OperatorRequest,
    OperatorResponse, Services, monotonic_now_ns, open_node,
};
use vservo_test_support::{KillOnDrop, unique_name};

const PATIENCE: Duration = Duration::from_secs(20);

#[test]
fn the_process_serves_status_and_publishes_set_points_per_frame() {
    let namespace = unique_name("controller", "process");
    let config_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/controller.toml");
    let mut process = KillOnDrop(
        Command::new(env!("CARGO_BIN_EXE_vservo-controller"))
            .arg("--config")
            .arg(&config_path)
            .arg("--namespace")
            .arg(&namespace)
            .stdout(Stdio::piped())
            .spawn()
            .expect("the controller binary starts"),
    );

    let (node, _) = open_node("controller-test").unwrap();
    let services = Services::new(&node, &namespace);
    let features = services.features().unwrap().outlet().unwrap();
    let poses = services.pose().unwrap().outlet().unwrap();
    let joint_states = services.joint_states().unwrap().outlet().unwrap();
    let setpoints = services.joint_setpoints().unwrap().inlet().unwrap();
    let screws = services.camera_velocity().unwrap().inlet().unwrap();
    let operator = services.operator().unwrap();
    let client = operator.client().unwrap();
    let started = Instant::now();
    while !operator.has_server() {
        assert!(started.elapsed() < PATIENCE, "the controller never served");
        std::thread::sleep(Duration::from_millis(20));
    }
    let call = |request: OperatorRequest| -> OperatorResponse {
        client
            .call(request, Duration::from_secs(5))
            .expect("answered")
    };
    let status = call(request(OperatorCommand::Status));
    assert_eq!(status.accepted, 1);
    assert_eq!(status.status.state, ControllerState::Idle as u32);
    assert!((status.status.goal_pose[2] - SEED_GOAL[2]).abs() < 1e-9);

    let config = shipped_config();
    let mut cell = Cell::at_start(&config);
    // One frame through the processes: the set point for exactly this frame comes back.
    let exchange = |cell: &mut Cell| -> (JointSetpoint, CameraVelocity) {
        cell.now_ns = monotonic_now_ns();
        joint_states.send_copy(cell.joint_state()).unwrap();
        let (f, p) = cell.frame();
        features.send_copy(f).unwrap();
        poses.send_copy(p).unwrap();
        let deadline = Instant::now() + PATIENCE;
        let mut setpoint = None;
        let mut screw = None;
        while setpoint.is_none() || screw.is_none() {
            assert!(
                Instant::now() < deadline,
                "no set point for frame {}",
                cell.sequence
            );
            while let Some(sample) = setpoints.subscriber.receive().unwrap() {
                if sample.payload().stamp.sequence == cell.sequence {
                    setpoint = Some(*sample.payload());
                }
            }
            while let Some(sample) = screws.subscriber.receive().unwrap() {
                if sample.payload().stamp.sequence == cell.sequence {
                    screw = Some(*sample.payload());
                }
            }
            if setpoint.is_none() || screw.is_none() {
                setpoints
                    .listener
                    .timed_wait(|_| {}, Duration::from_millis(5))
                    .unwrap();
            }
        }
        let setpoint = setpoint.unwrap();
        assert_eq!(setpoint.stamp.capture_time_ns, cell.now_ns);
        assert!(setpoint.publish_time_ns >= cell.now_ns);
        cell.apply(&setpoint);
        std::thread::sleep(Duration::from_millis(8));
        (setpoint, screw.unwrap())
    };

    for _ in 0..10 {
        let (setpoint, screw) = exchange(&mut cell);
        assert_eq!(setpoint.count, 6);
        assert!(setpoint.increments.iter().all(|v| *v == 0.0), "idle holds");
        assert!(screw.screw.iter().all(|v| *v == 0.0));
    }
    let response = call(request(OperatorCommand::Start));
    assert_eq!(response.accepted, 1, "{}", response.reason.as_str());
    assert_eq!(response.status.state, ControllerState::Servoing as u32);
    let mut last_sequence = 0;
    let mut moved = false;
    for _ in 0..60 {
        let (setpoint, screw) = exchange(&mut cell);
        assert!(setpoint.setpoint_sequence > last_sequence);
        last_sequence = setpoint.setpoint_sequence;
        moved |= screw.screw.iter().any(|v| v.abs() > 1e-3);
        // The tracker integrates screw × period per set point.
        assert_eq!(screw.period_s, config.period_s);
    }
    assert!(moved, "servoing commands camera motion");
    let (t_before, _) = Cell::at_start(&config).error(&SEED_GOAL);
    let (t_after, _) = cell.error(&SEED_GOAL);
    assert!(
        t_after < 0.5 * t_before,
        "closing in: {t_before} → {t_after} cm"
    );

    let status = call(request(OperatorCommand::Status)).status;
    assert_eq!(status.state, ControllerState::Servoing as u32);
    assert!(status.latency[2].samples >= 60, "{:?}", status.latency[2]);
    assert!(status.latency[2].p50_ns > 0);
    println!(
        "loop rate {:.1} Hz; capture → set point p50 {} µs, p99 {} µs, max {} µs",
        status.loop_rate_hz,
        status.latency[2].p50_ns / 1000,
        status.latency[2].p99_ns / 1000,
        status.latency[2].max_ns / 1000
    );
    assert!(status.loop_rate_hz > 20.0);

    // The tracker goes quiet: the stale deadline wakes the controller, which ramps down on
    // its timer and holds.
    std::thread::sleep(Duration::from_millis(400));
    let status = call(request(OperatorCommand::Status)).status;
    assert_eq!(status.state, ControllerState::Holding as u32);
    // Only the text crosses the process boundary; the time in it varies.
    let stale = Reason::StaleInputs {
        no_frame_for_ms: 0.0,
    }
    .to_string();
    let stale_prefix = stale.trim_end_matches("0.0 ms");
    assert!(
        status.last_reason.as_str().starts_with(stale_prefix),
        "{}",
        status.last_reason.as_str()
    );
    let mut ramp = Vec::new();
    while let Some(sample) = setpoints.subscriber.receive().unwrap() {
        ramp.push(*sample.payload());
    }
    assert!(
        ramp.len() > 1,
        "the stop ramp runs on the timer: {}",
        ramp.len()
    );
    assert!(ramp.iter().all(|s| s.stamp.sequence == cell.sequence - 1));
    assert!(ramp.last().unwrap().increments.iter().all(|v| *v == 0.0));

    // Frames again: holding stays holding until the operator starts.
    for _ in 0..5 {
        let (setpoint, _) = exchange(&mut cell);
        assert!(setpoint.increments.iter().all(|v| *v == 0.0));
    }
    let response = call(request(OperatorCommand::Start));
    assert_eq!(response.accepted, 1, "{}", response.reason.as_str());
    for _ in 0..10 {
        exchange(&mut cell);
    }
    let response = call(request(OperatorCommand::Stop));
    assert_eq!(response.accepted, 1);
    for _ in 0..40 {
        exchange(&mut cell);
    }
    let status = call(request(OperatorCommand::Status)).status;
    assert_eq!(status.state, ControllerState::Idle as u32);
    assert_eq!(
        status.last_reason.as_str(),
        Reason::OperatorStop.to_string()
    );

    let status = process.terminate(PATIENCE).status;
    assert!(status.success(), "{status:?}");
}
