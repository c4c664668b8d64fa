//! `vservoctl` against a fake controller: a thread with its own iceoryx2 node serving the
//! operator service in a namespace of its own, recording every request it receives.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use vservo_ctl::{CtlError, exit, run};
use vservo_messages::{
    ControllerState, ControllerStatus, DrivesMode, GoalKind, JointState, JointStreamState,
    JointsCommand, JointsRequest, JointsResponse, LatencyStatistics, LawCode, OperatorCommand,
    OperatorRequest, OperatorResponse, Services, Text, open_node,
};
use vservo_test_support::{ScratchDir, unique_name};

type Handler = dyn Fn(&OperatorRequest) -> OperatorResponse + Send;

/// A fake controller answering with `handler` (or never, when `silent`).
struct FakeController {
    requests: Arc<Mutex<Vec<OperatorRequest>>>,
    done: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl FakeController {
    fn start(namespace: &str, silent: bool, handler: Box<Handler>) -> Self {
        let requests = Arc::new(Mutex::new(Vec::new()));
        let done = Arc::new(AtomicBool::new(false));
        let ready = Arc::new(AtomicBool::new(false));
        let thread = {
            let (namespace, requests, done, ready) = (
                namespace.to_owned(),
                requests.clone(),
                done.clone(),
                ready.clone(),
            );
            std::thread::spawn(move || {
                let (node, _) = open_node("ctl-test-controller").unwrap();
                let services = Services::new(&node, &namespace);
                let server = services.operator().unwrap().server().unwrap();
                ready.store(true, Ordering::SeqCst);
                while !done.load(Ordering::SeqCst) {
                    if !silent {
                        server
                            .answer_pending(|request| {
                                requests.lock().unwrap().push(*request);
                                handler(request)
                            })
                            .unwrap();
                    }
                    std::thread::sleep(Duration::from_millis(1));
                }
            })
        };
        let start = Instant::now();
        while !ready.load(Ordering::SeqCst) {
            assert!(start.elapsed() < Duration::from_secs(10));
            std::thread::sleep(Duration::from_millis(1));
        }
        Self {
            requests,
            done,
            thread: Some(thread),
        }
    }

    fn requests(&self) -> Vec<OperatorRequest> {
        self.requests.lock().unwrap().clone()
    }
}

impl Drop for FakeController {
    fn drop(&mut self) {
        self.done.store(true, Ordering::SeqCst);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn latency(p50_us: u64, p99_us: u64, max_us: u64) -> LatencyStatistics {
    LatencyStatistics {
        samples: 600,
        p50_ns: p50_us * 1000,
        p99_ns: p99_us * 1000,
        max_ns: max_us * 1000,
    }
}

/// A status as a servoing controller would report it.
fn servoing_status() -> ControllerStatus {
    let mut joints = JointState {
        count: 6,
        stream_state: JointStreamState::Fresh as u32,
        drives_mode: DrivesMode::Operational as u32,
        end_to_end: latency(450, 800, 950),
        ..JointState::default()
    };
    joints.applied.sequence = 1234;
    joints.positions = [-0.0797818382, -0.34, -0.46, 0.0, 0.80, 0.1];
    joints.statuswords = [0x1237; 6];
    joints.statuswords[2] = 0x0218; // fault
    joints.fault_bits[2] = 0x0101; // generic + latched
    joints.bus.frames_sent = 7000;
    joints.bus.frames_received = 8000;
    joints.bus.error_state = 2;
    joints.fault = Text::new("joint 3 (node 3): drive fault (statusword 0x0218) (cycle 40)");
    joints.bus.error_frames = 3;
    joints.bus.dropped_frames = 2;
    ControllerStatus {
        state: ControllerState::Servoing as u32,
        law: LawCode::Hvs as u32,
        goal_kind: GoalKind::Pose as u32,
        goal_pose: [0.5, -0.5, 35.0, -0.3, 0.3, 0.0],
        pose_error: [0.1, -0.2, 1.5, 0.01, -0.02, 0.0],
        feature_error_norm: 0.0123,
        loop_rate_hz: 99.8,
        latency: [
            latency(120, 200, 310),
            latency(300, 420, 600),
            latency(330, 460, 640),
            latency(450, 800, 950),
        ],
        joints,
        last_reason: Text::new("start command"),
        ..ControllerStatus::default()
    }
}

fn accept(_: &OperatorRequest) -> OperatorResponse {
    OperatorResponse {
        accepted: 1,
        status: servoing_status(),
        ..OperatorResponse::default()
    }
}

fn ctl(namespace: &str, args: &[&str]) -> Result<vservo_ctl::Output, CtlError> {
    let mut all = vec![
        "vservoctl",
        "--namespace",
        namespace,
        "--timeout-ms",
        "3000",
    ];
    all.extend_from_slice(args);
    run(all)
}

#[test]
fn every_command_sends_its_request_fields() {
    let namespace = unique_name("ctl", "fields");
    let controller = FakeController::start(&namespace, false, Box::new(accept));
    let scratch = ScratchDir::new("ctl", "fields");
    let features = scratch.write(
        "goal.txt",
        "# the seed goal, model order\n0.1 0.1\n0.1 -0.1\n-0.1 0.1\n-0.1 -0.1\n0 0 # centre\n",
    );

    let out = ctl(&namespace, &["start", "--law", "ibvs"]).unwrap();
    assert_eq!(out.text, "start: accepted; state servoing, law hvs\n");
    ctl(&namespace, &["start"]).unwrap();
    ctl(&namespace, &["stop"]).unwrap();
    ctl(
        &namespace,
        &["retarget", "--pose", "-0.5,0.5,35,-0.3,0.3,0"],
    )
    .unwrap();
    ctl(
        &namespace,
        &["retarget", "--features", features.to_str().unwrap()],
    )
    .unwrap();
    ctl(&namespace, &["retarget", "--teach"]).unwrap();
    ctl(&namespace, &["status"]).unwrap();
    ctl(&namespace, &["fault-reset"]).unwrap();

    let requests = controller.requests();
    assert_eq!(requests.len(), 8);
    let command = |i: usize| OperatorCommand::from_code(requests[i].command);
    assert_eq!(command(0), Some(OperatorCommand::Start));
    assert_eq!(requests[0].law, LawCode::Ibvs as u32);
    assert_eq!(command(1), Some(OperatorCommand::Start));
    assert_eq!(requests[1].law, 0, "no --law: the configured law");
    assert_eq!(command(2), Some(OperatorCommand::Stop));
    assert_eq!(command(3), Some(OperatorCommand::Retarget));
    assert_eq!(requests[3].goal_kind, GoalKind::Pose as u32);
    assert_eq!(requests[3].goal_pose, [-0.5, 0.5, 35.0, -0.3, 0.3, 0.0]);
    assert_eq!(requests[4].goal_kind, GoalKind::Features as u32);
    assert_eq!(requests[4].goal_feature_count, 5);
    assert_eq!(
        &requests[4].goal_features[..5],
        &[
            [0.1, 0.1],
            [0.1, -0.1],
            [-0.1, 0.1],
            [-0.1, -0.1],
            [0.0, 0.0]
        ]
    );
    assert_eq!(requests[5].goal_kind, GoalKind::Teach as u32);
    assert_eq!(requests[5].goal_feature_count, 0);
    assert_eq!(command(6), Some(OperatorCommand::Status));
    assert_eq!(command(7), Some(OperatorCommand::FaultReset));
}

#[test]
fn status_renders_as_a_table_and_as_json() {
    let namespace = unique_name("ctl", "status");
    let _controller = FakeController::start(&namespace, false, Box::new(accept));

    let table = ctl(&namespace, &["status"]).unwrap().text;
    println!("{table}");
    for expected in [
        "state          servoing",
        "law            hvs",
        "goal           pose  X 0.500 Y -0.500 Z 35.000 cm  φ -0.3000 α 0.3000 ψ 0.0000 rad",
        "loop rate      99.8 Hz",
        "last reason    start command",
        "tracker              600      300.0      420.0      600.0",
        "can-write            600      450.0      800.0      950.0",
        "drives: operational; stream fresh, last applied frame 1234",
        "drive fault: joint 3 (node 3): drive fault (statusword 0x0218) (cycle 40)",
        "operation enabled",
        "fault                    0x0218      generic, latched by the joint driver",
        "bus: error passive, 7000 sent, 8000 received, 0 errors, 3 error frames, 2 dropped, 0 missed cycles",
    ] {
        assert!(table.contains(expected), "missing {expected:?} in\n{table}");
    }

    let json = ctl(&namespace, &["status", "--json"]).unwrap().text;
    let value: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(value["state"], "servoing");
    assert_eq!(value["law"], "hvs");
    assert_eq!(value["goal"]["kind"], "pose");
    assert_eq!(value["goal"]["pose"][2], 35.0);
    assert_eq!(value["errors"]["pose"][2], 1.5);
    assert_eq!(value["errors"]["feature_norm"], 0.0123);
    assert_eq!(value["loop_rate_hz"], 99.8);
    for (stage, p99) in vservo_messages::STAGES
        .iter()
        .zip([200.0, 420.0, 460.0, 800.0])
    {
        assert_eq!(value["latency_us"][stage]["p99"], p99, "{stage}");
        assert_eq!(value["latency_us"][stage]["samples"], 600, "{stage}");
    }
    assert_eq!(value["latency_us"]["camera"]["p50"], 120.0);
    assert_eq!(value["latency_us"]["camera"]["max"], 310.0);
    let drives = &value["drives"];
    assert_eq!(drives["mode"], "operational");
    assert_eq!(drives["stream"], "fresh");
    assert_eq!(drives["end_to_end_us"]["max"], 950.0);
    assert_eq!(drives["bus"]["error_state"], "error passive");
    assert_eq!(drives["bus"]["dropped_frames"], 2);
    assert_eq!(drives["joints"].as_array().unwrap().len(), 6);
    assert_eq!(drives["joints"][0]["state"], "operation enabled");
    assert_eq!(drives["joints"][0]["statusword"], "0x1237");
    assert_eq!(drives["joints"][2]["state"], "fault");
    assert_eq!(drives["joints"][2]["fault_bits"], 0x0101);
    assert_eq!(
        drives["joints"][2]["faults"],
        serde_json::json!(["generic", "latched by the joint driver"])
    );
    assert_eq!(value["last_reason"], "start command");
}

#[test]
fn a_refusal_is_an_error_with_the_controllers_reason() {
    let namespace = unique_name("ctl", "refused");
    let controller = FakeController::start(
        &namespace,
        false,
        Box::new(|_| OperatorResponse {
            accepted: 0,
            reason: Text::new("goal out of view: feature 3 leaves the image"),
            ..OperatorResponse::default()
        }),
    );
    let error = ctl(&namespace, &["retarget", "--pose", "0,0,5,0,0,0"]).unwrap_err();
    assert_eq!(error.exit_code(), exit::REFUSED);
    assert_eq!(
        error.to_string(),
        "retarget refused: goal out of view: feature 3 leaves the image"
    );
    assert_eq!(controller.requests().len(), 1);
}

#[test]
fn no_controller_says_vservo_is_not_running() {
    let namespace = unique_name("ctl", "down");
    let error = ctl(&namespace, &["status"]).unwrap_err();
    assert_eq!(error.exit_code(), exit::NOT_RUNNING);
    assert_eq!(
        error.to_string(),
        format!("vservo is not running (no controller answers on {namespace}/operator/commands)")
    );
}

#[test]
fn a_silent_controller_is_a_time_out() {
    let namespace = unique_name("ctl", "silent");
    let _controller = FakeController::start(&namespace, true, Box::new(accept));
    let start = Instant::now();
    let error = run([
        "vservoctl",
        "--namespace",
        &namespace,
        "--timeout-ms",
        "150",
        "stop",
    ])
    .unwrap_err();
    assert!(start.elapsed() < Duration::from_secs(5));
    assert_eq!(error.exit_code(), exit::COMMUNICATION);
    assert!(error.to_string().contains("within 150 ms"), "{error}");
}

#[test]
fn bad_input_is_one_line_and_sends_nothing() {
    let namespace = unique_name("ctl", "bad");
    let controller = FakeController::start(&namespace, false, Box::new(accept));
    let scratch = ScratchDir::new("ctl", "bad");
    let short = scratch.write("short.txt", "0.1 0.1\n0.1 -0.1\n0.2\n");
    let missing = std::env::temp_dir().join("vservo-ctl-test-no-such-file.txt");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["frobnicate"], "unrecognized subcommand 'frobnicate'"),
        (vec![], "a command is required"),
        (
            vec!["start", "--law", "magic"],
            "invalid value 'magic' for '--law",
        ),
        (vec!["retarget"], "required arguments were not provided"),
        (
            vec!["retarget", "--pose", "1,2,3", "--teach"],
            "cannot be used with",
        ),
        (
            vec!["retarget", "--pose", "1,2,3,4,5"],
            "--pose: needs 6 comma-separated values X,Y,Z,φ,α,ψ (cm, rad), got 5",
        ),
        (
            vec!["retarget", "--pose", "0,0,30,0,abc,0"],
            "--pose: component 5 (α) is not a number: \"abc\"",
        ),
        (
            vec!["retarget", "--pose", "0,0,0,0,0,0"],
            "--pose: component 3 (Z) must be > 0",
        ),
        (
            vec!["retarget", "--features", short.to_str().unwrap()],
            "short.txt\" line 3: expected two numbers `u v`, got 1 values",
        ),
        (
            vec!["retarget", "--features", missing.to_str().unwrap()],
            "cannot read features file",
        ),
        (vec!["status", "--timeout-ms", "0"], "must be at least 1 ms"),
    ];
    for (args, expected) in cases {
        let error = ctl(&namespace, &args).unwrap_err();
        let line = vservo_runtime::shell::error_chain(&error);
        assert!(line.contains(expected), "{args:?}: {line:?}");
        assert_eq!(line.lines().count(), 1, "{args:?}: {line:?}");
        assert_eq!(error.exit_code(), exit::USAGE, "{args:?}");
    }
    assert!(
        controller.requests().is_empty(),
        "{:?}",
        controller.requests()
    );
    // The controller was there all along: a good command reaches it.
    ctl(&namespace, &["status"]).unwrap();
    assert_eq!(controller.requests().len(), 1);
}

#[test]
fn help_is_available_everywhere() {
    for args in [
        vec!["vservoctl", "--help"],
        vec!["vservoctl", "start", "--help"],
        vec!["vservoctl", "retarget", "--help"],
        vec!["vservoctl", "status", "--help"],
        vec!["vservoctl", "help", "fault-reset"],
    ] {
        let out = run(args.clone()).unwrap();
        assert!(
            out.text.contains("Usage: vservoctl"),
            "{args:?}: {}",
            out.text
        );
    }
    let retarget = run(["vservoctl", "retarget", "--help"]).unwrap().text;
    assert!(retarget.contains("--teach") && retarget.contains("X,Y,Z,φ,α,ψ"));
}

#[test]
fn the_binary_prints_one_line_and_exits_with_the_code() {
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_vservoctl"))
        .args([
            "--namespace",
            &unique_name("ctl", "binary"),
            "status",
            "--json",
        ])
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(i32::from(exit::NOT_RUNNING)));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.starts_with("vservoctl: vservo is not running"),
        "{stderr}"
    );
    assert!(output.stdout.is_empty());
}

/// A fake joint driver: a thread serving the drives' command service, in standby until an
/// enable, refusing a fault reset without a fault.
struct FakeJointDriver {
    commands: Arc<Mutex<Vec<JointsCommand>>>,
    done: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl FakeJointDriver {
    fn start(namespace: &str) -> Self {
        let commands = Arc::new(Mutex::new(Vec::new()));
        let done = Arc::new(AtomicBool::new(false));
        let ready = Arc::new(AtomicBool::new(false));
        let thread = {
            let (namespace, commands, done, ready) = (
                namespace.to_owned(),
                commands.clone(),
                done.clone(),
                ready.clone(),
            );
            std::thread::spawn(move || {
                let (node, _) = open_node("ctl-test-joints").unwrap();
                let services = Services::new(&node, &namespace);
                let server = services.joints_commands().unwrap().server().unwrap();
                ready.store(true, Ordering::SeqCst);
                let mut mode = DrivesMode::Standby;
                while !done.load(Ordering::SeqCst) {
                    server
                        .answer_pending(|request: &JointsRequest| {
                            let command = JointsCommand::from_code(request.command).unwrap();
                            commands.lock().unwrap().push(command);
                            let (accepted, reason) = match command {
                                JointsCommand::Enable => {
                                    mode = DrivesMode::Operational;
                                    (1, "")
                                }
                                JointsCommand::Disable => {
                                    mode = DrivesMode::Standby;
                                    (1, "")
                                }
                                JointsCommand::FaultReset => (0, "no fault latched"),
                                JointsCommand::Home => (0, "no drive's profile homes"),
                            };
                            JointsResponse {
                                accepted,
                                drives_mode: mode as u32,
                                reason: Text::new(reason),
                            }
                        })
                        .unwrap();
                    std::thread::sleep(Duration::from_millis(1));
                }
            })
        };
        while !ready.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(1));
        }
        Self {
            commands,
            done,
            thread: Some(thread),
        }
    }
}

impl Drop for FakeJointDriver {
    fn drop(&mut self) {
        self.done.store(true, Ordering::SeqCst);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

#[test]
fn enable_and_disable_go_to_the_joint_driver_and_fault_reset_to_both() {
    let namespace = unique_name("ctl", "drives");
    let error = ctl(&namespace, &["enable"]).unwrap_err();
    assert_eq!(error.exit_code(), exit::NOT_RUNNING);
    assert_eq!(
        error.to_string(),
        format!("vservo is not running (no joint driver answers on {namespace}/joints/commands)")
    );
    let controller = FakeController::start(&namespace, false, Box::new(accept));
    // A fault reset reaches the controller even without a joint driver.
    let out = ctl(&namespace, &["fault-reset"]).unwrap();
    assert_eq!(
        out.text,
        "fault-reset: accepted; state servoing, law hvs; drives: no joint driver running\n"
    );

    let drives = FakeJointDriver::start(&namespace);
    let out = ctl(&namespace, &["enable"]).unwrap();
    assert_eq!(out.text, "enable: accepted; drives: operational\n");
    let out = ctl(&namespace, &["disable"]).unwrap();
    assert_eq!(
        out.text,
        "disable: accepted; drives: switched on, not enabled\n"
    );
    let out = ctl(&namespace, &["fault-reset"]).unwrap();
    assert_eq!(
        out.text,
        "fault-reset: accepted; state servoing, law hvs; drives: no fault latched (switched on, not enabled)\n"
    );
    let error = ctl(&namespace, &["home"]).unwrap_err();
    assert_eq!(error.exit_code(), exit::REFUSED);
    assert_eq!(error.to_string(), "home refused: no drive's profile homes");
    assert_eq!(
        *drives.commands.lock().unwrap(),
        [
            JointsCommand::Enable,
            JointsCommand::Disable,
            JointsCommand::FaultReset,
            JointsCommand::Home
        ]
    );
    // Enable and disable never reach the controller; each fault reset does.
    let to_controller: Vec<_> = controller
        .requests()
        .iter()
        .map(|r| OperatorCommand::from_code(r.command))
        .collect();
    assert_eq!(
        to_controller,
        [
            Some(OperatorCommand::FaultReset),
            Some(OperatorCommand::FaultReset)
        ]
    );
}
