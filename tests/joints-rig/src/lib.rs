//! Test-only: the joint-driver test rigs. [`scenarios`]: the cell scenarios (a master and
//! simulated amplifiers on any bus, by cycles of a manual clock) that the host-bus and vcan
//! suites share. The rest: the controller's side of a running joint-driver process. [`Controller`]
//! publishes set points and collects the joint states of a namespace; [`follow_hold_stop`]
//! is the exchange both the host-bus and the vcan process tests check; [`Children`]
//! (`vservo_test_support::Children`) ends the processes a test started, also when it fails
//! half-way. Assertions go by received joint states, never by wall time (the patience only
//! detects a broken exchange).

pub mod scenarios;

use std::time::{Duration, Instant};

pub use vservo_test_support::Children;

use vservo_messages::iceoryx2::prelude::{Node, WaitSet, ipc};
use vservo_messages::{
    CommandClient, DrivesMode, Inlet, JointSetpoint, JointState, JointStreamState, JointsCommand,
    JointsRequest, JointsResponse, MessageError, Outlet, Services, Shutdown, Stamp, Wake,
    monotonic_now_ns, open_node, wait, waitset,
};

/// The set-point publisher and joint-state subscriber of one namespace, with every state
/// received so far.
pub struct Controller {
    states: Inlet<JointState, ()>,
    set_points: Outlet<JointSetpoint, ()>,
    /// The operator's commands to the drives, as `vservoctl enable` sends them.
    commands: CommandClient<JointsRequest, JointsResponse>,
    shutdown: Shutdown,
    waitset: WaitSet<ipc::Service>,
    pub received: Vec<JointState>,
    patience: Duration,
    started: Instant,
    /// Last field, dropped last: the ports belong to it.
    _node: Node<ipc::Service>,
}

impl Controller {
    /// Opens the services of `namespace` (before the joint driver starts, so that no state
    /// is missed); `patience` bounds every wait.
    pub fn open(name: &str, namespace: &str, patience: Duration) -> Self {
        let (node, _) = open_node(name).expect("node");
        let services = Services::new(&node, namespace);
        let states = services.joint_states().unwrap().inlet().unwrap();
        let set_points = services.joint_setpoints().unwrap().outlet().unwrap();
        let commands = services.joints_commands().unwrap().client().unwrap();
        Self {
            states,
            set_points,
            commands,
            shutdown: Shutdown::install().unwrap(),
            waitset: waitset().unwrap(),
            received: Vec::new(),
            patience,
            started: Instant::now(),
            _node: node,
        }
    }

    /// Waits (up to `timeout`) for joint states and appends them; whether any came.
    pub fn receive(&mut self, timeout: Duration) -> bool {
        assert!(
            self.started.elapsed() < self.patience,
            "no joint states: {:?}",
            self.received.last()
        );
        {
            let _states = self
                .waitset
                .attach_notification(&self.states.listener)
                .unwrap();
            let _signal = self.waitset.attach_notification(&self.shutdown).unwrap();
            if let Wake::Shutdown = wait(
                &self.waitset,
                &[&self.states.listener],
                &self.shutdown,
                timeout,
            )
            .unwrap()
            {
                panic!("the test itself was interrupted");
            }
        }
        let before = self.received.len();
        self.collect();
        self.received.len() > before
    }

    /// Appends the states waiting in the subscriber, without waiting.
    pub fn collect(&mut self) {
        while let Some(sample) = self.states.subscriber.receive().unwrap() {
            self.received.push(*sample.payload());
        }
    }

    /// Receives until `states` more have come.
    pub fn receive_states(&mut self, states: usize) {
        let until = self.received.len() + states;
        while self.received.len() < until {
            self.receive(Duration::from_secs(5));
        }
    }

    /// Drops the states waiting in the subscriber (a dead driver's).
    pub fn discard_waiting(&self) {
        while self.states.subscriber.receive().unwrap().is_some() {}
    }

    pub fn last(&self) -> JointState {
        *self.received.last().expect("a joint state")
    }

    /// Sends `command` to the joint driver (waiting for its server, within the patience)
    /// and returns the answer.
    pub fn command(&mut self, command: JointsCommand) -> JointsResponse {
        let request = JointsRequest {
            command: command as u32,
            ..JointsRequest::default()
        };
        loop {
            assert!(
                self.started.elapsed() < self.patience,
                "the joint driver does not answer {command:?}"
            );
            match self.commands.call(request, Duration::from_secs(5)) {
                Ok(response) => return response,
                Err(MessageError::NoServer { .. } | MessageError::NoAnswer { .. }) => {
                    std::thread::sleep(Duration::from_millis(20));
                }
                Err(error) => panic!("{command:?}: {error}"),
            }
        }
    }

    /// The operator's enable: accepted, then states until the drives are operational.
    pub fn enable(&mut self) {
        let response = self.command(JointsCommand::Enable);
        assert_eq!(response.accepted, 1, "enable: {}", response.reason.as_str());
        self.collect();
        while self.received.last().map(|s| s.drives_mode) != Some(DrivesMode::Operational as u32) {
            self.receive(Duration::from_secs(5));
        }
    }

    /// Publishes set point `sequence` of `session` (0: none), `increment` on each of the
    /// first `joints` joints; returns its publish (and capture) time.
    pub fn publish(
        &self,
        session: (u32, u64),
        sequence: u64,
        joints: usize,
        increment: f64,
    ) -> u64 {
        self.publish_over(session, sequence, joints, increment, 0)
    }

    /// [`publish`](Self::publish) with increments spanning `period_ns` (the controller's
    /// period: the driver spreads them over it).
    pub fn publish_over(
        &self,
        session: (u32, u64),
        sequence: u64,
        joints: usize,
        increment: f64,
        period_ns: u64,
    ) -> u64 {
        let now = monotonic_now_ns();
        let mut set_point = JointSetpoint {
            stamp: Stamp {
                sequence,
                capture_time_ns: now,
            },
            setpoint_sequence: sequence,
            publish_time_ns: now,
            count: joints as u32,
            session: session.0,
            session_start_ns: session.1,
            period_ns,
            ..JointSetpoint::default()
        };
        set_point.increments[..joints].fill(increment);
        self.set_points.send_copy(set_point).unwrap();
        now
    }
}

/// The stream [`follow_hold_stop`] sends.
#[derive(Debug, Clone, Copy)]
pub struct Stream {
    pub joints: usize,
    pub set_points: u64,
    pub increment_rad: f64,
    /// How far the joints may end from the increments' sum (the drives' lag, rounding).
    pub tolerance_rad: f64,
    /// States to wait for the servo lag to settle, and for an ignored set point to show.
    pub settle_states: usize,
}

/// What [`follow_hold_stop`] saw: the first state, and the state at the stop.
#[derive(Debug, Clone, Copy)]
pub struct StreamRun {
    pub first: JointState,
    pub at_stop: JointState,
}

fn stream_state(state: &JointState) -> Option<JointStreamState> {
    JointStreamState::from_code(state.stream_state)
}

/// The states of a stream that went stale, from its last applied set point on: Fresh, then
/// Holding, then Stopped, in that order. Returns how many states were Fresh (the cycles
/// before the hold).
pub fn holds_then_stops(states: &[JointState]) -> usize {
    let after: Vec<_> = states
        .iter()
        .map(|state| stream_state(state).unwrap())
        .collect();
    let holding = after
        .iter()
        .position(|state| *state == JointStreamState::Holding)
        .expect("a stale stream holds before it stops");
    let stopped = after
        .iter()
        .position(|state| *state == JointStreamState::Stopped)
        .unwrap();
    assert!(holding < stopped, "{after:?}");
    assert!(
        after[..holding]
            .iter()
            .all(|state| *state == JointStreamState::Fresh),
        "{after:?}"
    );
    holding
}

/// The exchange with a freshly started driver: its first state waits for set points; the
/// set points, one at a time (the next once the previous is on the bus), are applied and
/// their increments integrated in full; the stream then goes stale — Fresh, Holding, then
/// Stopped, in that order — and a later set point is ignored (nothing moves).
pub fn follow_hold_stop(controller: &mut Controller, stream: &Stream) -> StreamRun {
    while !controller.receive(Duration::from_secs(5)) {}
    let first = controller.received[0];
    assert_eq!(first.count, stream.joints as u32);
    assert_eq!(stream_state(&first), Some(JointStreamState::Waiting));
    assert_eq!(
        first.drives_mode,
        DrivesMode::Standby as u32,
        "enabled without the operator"
    );
    controller.enable();

    let mut sent = 0;
    while sent < stream.set_points {
        if controller.last().applied.sequence == sent {
            sent += 1;
            controller.publish((0, 0), sent, stream.joints, stream.increment_rad);
        }
        controller.receive(Duration::from_secs(5));
    }
    while controller.last().applied.sequence != stream.set_points {
        controller.receive(Duration::from_secs(5));
    }
    let received = &controller.received;
    let last_applied = received
        .iter()
        .position(|state| state.applied.sequence == stream.set_points)
        .unwrap();
    let fresh = received[last_applied];
    assert_eq!(stream_state(&fresh), Some(JointStreamState::Fresh));
    assert!(fresh.end_to_end.samples == stream.set_points && fresh.end_to_end.max_ns > 0);
    assert!(fresh.write_time_ns >= fresh.applied.capture_time_ns);

    // Stale: holding, then the controlled stop.
    while stream_state(&controller.last()) != Some(JointStreamState::Stopped) {
        controller.receive(Duration::from_secs(5));
    }
    holds_then_stops(&controller.received[last_applied..]);

    // The driver integrates the increments into its goal and the command reaches it well
    // within the stale limit, so once the servo lag has settled the joints moved by the sum.
    controller.receive_states(stream.settle_states);
    let at_stop = controller.last();
    let expected = stream.set_points as f64 * stream.increment_rad;
    for joint in 0..stream.joints {
        let moved = at_stop.positions[joint] - first.positions[joint];
        assert!(
            (moved - expected).abs() < stream.tolerance_rad,
            "joint {joint} moved {moved} rad, increments sum to {expected}"
        );
        assert_eq!(at_stop.fault_bits[joint], 0);
    }

    // After the stop a set point is ignored: the joints do not move.
    let ignored_sequence = stream.set_points + 1;
    controller.publish(
        (0, 0),
        ignored_sequence,
        stream.joints,
        stream.increment_rad,
    );
    controller.receive_states(stream.settle_states);
    let ignored = controller.last();
    assert_eq!(ignored.applied.sequence, stream.set_points);
    assert_eq!(stream_state(&ignored), Some(JointStreamState::Stopped));
    for joint in 0..stream.joints {
        assert!(
            (ignored.positions[joint] - at_stop.positions[joint]).abs()
                < stream.tolerance_rad / 10.0,
            "joint {joint} moved after the stop"
        );
    }
    StreamRun { first, at_stop }
}
