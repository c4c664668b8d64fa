//! Service names and QoS. Every process opens its services through [`Services`], so a
//! publisher and a subscriber can never ask for different settings (iceoryx2 refuses to open
//! a service whose static configuration differs from the one requested).
//!
//! QoS choices, and why (see docs/messages.md):
//! - Streams at frame rate (frames, features, pose, set points, joint states) use **safe
//!   overflow**: a full subscriber queue drops its *oldest* sample instead of blocking the
//!   publisher. A consumer that falls behind must never stall the camera or the CAN cycle,
//!   and after a hiccup the newest data is the useful data. Losses are never silent: every
//!   message carries the frame's sequence number (set points their own counter too), so the
//!   consumer sees the gap. Safe overflow also avoids iceoryx2 0.10's silent drop of a sample
//!   sent to a subscriber that is full but not yet connected (that path only exists without
//!   safe overflow).
//! - **History 0** everywhere: a late subscriber must not act on stale data (a controller
//!   starting on a pose from seconds ago); the next sample comes within one period.
//! - Buffer sizes hold a few periods (4 × 10 ms at 100 Hz): enough to ride out a scheduling
//!   hiccup, short enough that the queue never hides a stalled consumer for long.
//! - Operator commands are request-response without safe overflow and without
//!   fire-and-forget: a command is either delivered and answered or the client gets an error.

use std::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

use crate::MessageError;
use crate::payloads::{
    CameraVelocity, FrameHeader, JointSetpoint, JointState, JointsRequest, JointsResponse,
    OperatorRequest, OperatorResponse, PoseEstimate, SimTruth, TrackedFeatures, TrackerRequest,
    TrackerResponse,
};

/// Service names below the namespace (`<namespace>/<name>`).
pub mod names {
    pub const FRAMES: &str = "camera/frames";
    pub const FEATURES: &str = "tracker/features";
    pub const POSE: &str = "tracker/pose";
    pub const JOINT_SETPOINTS: &str = "controller/joint-setpoints";
    pub const JOINT_STATES: &str = "joints/states";
    /// The commanded camera screw per frame (controller → tracker EKF).
    pub const CAMERA_VELOCITY: &str = "controller/camera-velocity";
    /// Ground truth of the simulated cell (cell → `sim` camera source, tests).
    pub const SIM_TRUTH: &str = "sim/truth";
    /// Request-response: teach / re-acquire (controller → tracker); responses on
    /// [`TRACKER_RESPONSES`].
    pub const TRACKER: &str = "tracker/commands";
    pub const TRACKER_RESPONSES: &str = "tracker/responses";
    /// Request-response; its request event has the same name, its response event
    /// [`OPERATOR_RESPONSES`].
    pub const OPERATOR: &str = "operator/commands";
    pub const OPERATOR_RESPONSES: &str = "operator/responses";
    /// Request-response: enable, disable, fault reset of the drives (`vservoctl` → joint
    /// driver); responses on [`JOINTS_RESPONSES`].
    pub const JOINTS: &str = "joints/commands";
    pub const JOINTS_RESPONSES: &str = "joints/responses";
}

/// The namespace of a normal installation; tests use their own so they can run in parallel.
pub const DEFAULT_NAMESPACE: &str = "vservo";

/// Event ids on every companion event service.
pub mod events {
    use iceoryx2::prelude::EventId;
    /// A sample (or request/response) was sent.
    pub const DATA: EventId = EventId::new(0);
    /// A notifier (publisher side) appeared.
    pub const PEER_CREATED: EventId = EventId::new(1);
    /// A notifier was dropped (the publisher ended cleanly).
    pub const PEER_DROPPED: EventId = EventId::new(2);
    /// A notifier's process died (reported by whoever cleans up the dead node).
    pub const PEER_DIED: EventId = EventId::new(3);
    pub const MAX: usize = 3;
}

/// The publish-subscribe settings of one stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamQos {
    pub history: usize,
    /// Samples a subscriber's queue holds.
    pub buffer: usize,
    /// Samples a subscriber may hold at once (borrowed, not yet dropped).
    pub borrowed: usize,
    pub safe_overflow: bool,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub max_nodes: usize,
}

/// Frames: one camera, up to 4 readers (tracker, recorder, viewer, test); a reader may hold
/// 2 frames (the one being tracked and the next, for a pipelined tracker).
pub const FRAME_QOS: StreamQos = StreamQos {
    history: 0,
    buffer: 4,
    borrowed: 2,
    safe_overflow: true,
    max_publishers: 1,
    max_subscribers: 4,
    max_nodes: 8,
};

/// Small per-frame messages (features, pose, set points, joint states).
pub const STATE_QOS: StreamQos = StreamQos {
    history: 0,
    buffer: 4,
    borrowed: 2,
    safe_overflow: true,
    max_publishers: 1,
    max_subscribers: 4,
    max_nodes: 8,
};

/// Operator commands: a few `vservoctl` clients, one server (the controller).
pub const OPERATOR_MAX_CLIENTS: usize = 4;

/// A stream: its publish-subscribe service and the companion event service of the same name.
#[derive(Debug)]
pub struct Stream<P: Debug + IceoryxSend + ?Sized + 'static, H: Debug + ZeroCopySend + 'static> {
    name: String,
    qos: StreamQos,
    pub data: publish_subscribe::PortFactory<ipc::Service, P, H>,
    pub event: event::PortFactory<ipc::Service>,
}

/// The sending end of a stream: publisher plus notifier.
#[derive(Debug)]
pub struct Outlet<P: Debug + IceoryxSend + ?Sized + 'static, H: Debug + ZeroCopySend + 'static> {
    service: String,
    pub publisher: Publisher<ipc::Service, P, H>,
    notifier: Notifier<ipc::Service>,
}

/// The receiving end of a stream: subscriber plus the listener to attach to a WaitSet.
#[derive(Debug)]
pub struct Inlet<P: Debug + IceoryxSend + ?Sized + 'static, H: Debug + ZeroCopySend + 'static> {
    pub subscriber: Subscriber<ipc::Service, P, H>,
    pub listener: Listener<ipc::Service>,
}

fn service_name(full: &str) -> Result<ServiceName, MessageError> {
    ServiceName::new(full).map_err(|source| MessageError::InvalidName {
        name: full.to_owned(),
        reason: format!("{source:?}"),
    })
}

fn open_event(
    node: &Node<ipc::Service>,
    full: &str,
    max_notifiers: usize,
    max_listeners: usize,
) -> Result<event::PortFactory<ipc::Service>, MessageError> {
    node.service_builder(&service_name(full)?)
        .event()
        .max_notifiers(max_notifiers)
        .max_listeners(max_listeners)
        .event_id_max_value(events::MAX)
        .notifier_created_event(events::PEER_CREATED)
        .notifier_dropped_event(events::PEER_DROPPED)
        .notifier_dead_event(events::PEER_DIED)
        .open_or_create()
        .map_err(|source| MessageError::service(full, "event", source))
}

impl<P: Debug + IceoryxSend + ?Sized + 'static, H: Debug + ZeroCopySend + 'static> Stream<P, H> {
    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn qos(&self) -> StreamQos {
        self.qos
    }

    fn notifier(&self) -> Result<Notifier<ipc::Service>, MessageError> {
        self.event
            .notifier_builder()
            .create()
            .map_err(|source| MessageError::port(&self.name, "notifier", source))
    }

    /// A subscriber with the stream's buffer size and a listener on its event service.
    pub fn inlet(&self) -> Result<Inlet<P, H>, MessageError> {
        let subscriber = self
            .data
            .subscriber_builder()
            .buffer_size(self.qos.buffer)
            .create()
            .map_err(|source| MessageError::port(&self.name, "subscriber", source))?;
        let listener = self
            .event
            .listener_builder()
            .create()
            .map_err(|source| MessageError::port(&self.name, "listener", source))?;
        Ok(Inlet {
            subscriber,
            listener,
        })
    }

    /// Number of subscribers connected now (the camera can wait for its consumers).
    pub fn subscribers(&self) -> usize {
        self.data.dynamic_config().number_of_subscribers()
    }
}

impl<P: Debug + ZeroCopySend, H: Debug + ZeroCopySend + 'static> Stream<P, H> {
    /// A publisher of fixed-size samples (one loan at a time) and a notifier.
    pub fn outlet(&self) -> Result<Outlet<P, H>, MessageError> {
        let publisher = self
            .data
            .publisher_builder()
            .max_loaned_samples(1)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|source| MessageError::port(&self.name, "publisher", source))?;
        Ok(Outlet {
            service: self.name.clone(),
            publisher,
            notifier: self.notifier()?,
        })
    }
}

impl<H: Debug + ZeroCopySend + 'static> Stream<[u8], H> {
    /// A publisher of byte slices up to `max_len` bytes (preallocated: never resized) and a
    /// notifier.
    pub fn slice_outlet(&self, max_len: usize) -> Result<Outlet<[u8], H>, MessageError> {
        let publisher = self
            .data
            .publisher_builder()
            .initial_max_slice_len(max_len)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|source| MessageError::port(&self.name, "publisher", source))?;
        Ok(Outlet {
            service: self.name.clone(),
            publisher,
            notifier: self.notifier()?,
        })
    }
}

impl<P: Debug + IceoryxSend + ?Sized + 'static, H: Debug + ZeroCopySend + 'static> Outlet<P, H> {
    /// Wakes the stream's listeners; call after each `send`.
    pub fn notify(&self) -> Result<(), MessageError> {
        self.notifier
            .notify_with_custom_event_id(events::DATA)
            .map(|_| ())
            .map_err(|source| MessageError::send(&self.service, source))
    }

    pub fn service(&self) -> &str {
        &self.service
    }
}

impl<P: Debug + ZeroCopySend + Copy + 'static, H: Debug + ZeroCopySend + Default + 'static>
    Outlet<P, H>
{
    /// Sends a copy of a small value and notifies; returns the number of subscribers reached.
    pub fn send_copy(&self, value: P) -> Result<usize, MessageError> {
        let reached = self
            .publisher
            .send_copy(value)
            .map_err(|source| MessageError::send(&self.service, source))?;
        self.notify()?;
        Ok(reached)
    }
}

/// A request-response service plus its two event services (requests wake the server,
/// responses wake the clients). One server; [`OPERATOR_MAX_CLIENTS`] clients.
#[derive(Debug)]
pub struct CommandService<Req: Debug + ZeroCopySend + 'static, Resp: Debug + ZeroCopySend + 'static>
{
    name: String,
    pub commands: request_response::PortFactory<ipc::Service, Req, (), Resp, ()>,
    pub request_event: event::PortFactory<ipc::Service>,
    pub response_event: event::PortFactory<ipc::Service>,
}

/// The operator commands (server: the controller; clients: `vservoctl`).
pub type OperatorService = CommandService<OperatorRequest, OperatorResponse>;
/// The tracker's commands (server: the tracker; client: the controller).
pub type TrackerService = CommandService<TrackerRequest, TrackerResponse>;
/// The drives' power commands (server: the joint driver; clients: `vservoctl`, tests).
pub type JointsService = CommandService<JointsRequest, JointsResponse>;

/// The answering end of a [`CommandService`]: attach [`CommandServer::listener`] to the
/// WaitSet, then call [`CommandServer::answer_pending`] when it fires.
#[derive(Debug)]
pub struct CommandServer<Req: Debug + ZeroCopySend + 'static, Resp: Debug + ZeroCopySend + 'static>
{
    service: String,
    server: iceoryx2::port::server::Server<ipc::Service, Req, (), Resp, ()>,
    pub listener: Listener<ipc::Service>,
    response_notifier: Notifier<ipc::Service>,
}

/// The asking end of a [`CommandService`].
#[derive(Debug)]
pub struct CommandClient<Req: Debug + ZeroCopySend + 'static, Resp: Debug + ZeroCopySend + 'static>
{
    service: String,
    commands: request_response::PortFactory<ipc::Service, Req, (), Resp, ()>,
    client: iceoryx2::port::client::Client<ipc::Service, Req, (), Resp, ()>,
    request_notifier: Notifier<ipc::Service>,
    response_listener: Listener<ipc::Service>,
}

impl<Req, Resp> CommandService<Req, Resp>
where
    Req: Debug + ZeroCopySend + Copy + Default + 'static,
    Resp: Debug + ZeroCopySend + Copy + Default + 'static,
{
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Whether a server is answering now (`vservoctl` says "daemon not running" otherwise).
    pub fn has_server(&self) -> bool {
        self.commands.dynamic_config().number_of_servers() > 0
    }

    pub fn server(&self) -> Result<CommandServer<Req, Resp>, MessageError> {
        // The listener first: a client that sees the server must find someone to wake.
        let listener = self
            .request_event
            .listener_builder()
            .create()
            .map_err(|source| MessageError::port(&self.name, "listener", source))?;
        let server = self
            .commands
            .server_builder()
            .create()
            .map_err(|source| MessageError::port(&self.name, "server", source))?;
        let response_notifier = self
            .response_event
            .notifier_builder()
            .create()
            .map_err(|source| MessageError::port(&self.name, "notifier", source))?;
        Ok(CommandServer {
            service: self.name.clone(),
            server,
            listener,
            response_notifier,
        })
    }

    pub fn client(&self) -> Result<CommandClient<Req, Resp>, MessageError> {
        let client = self
            .commands
            .client_builder()
            .create()
            .map_err(|source| MessageError::port(&self.name, "client", source))?;
        let request_notifier = self
            .request_event
            .notifier_builder()
            .create()
            .map_err(|source| MessageError::port(&self.name, "notifier", source))?;
        let response_listener = self
            .response_event
            .listener_builder()
            .create()
            .map_err(|source| MessageError::port(&self.name, "listener", source))?;
        Ok(CommandClient {
            service: self.name.clone(),
            commands: self.commands.clone(),
            client,
            request_notifier,
            response_listener,
        })
    }
}

impl<Req, Resp> CommandServer<Req, Resp>
where
    Req: Debug + ZeroCopySend + Copy + Default + 'static,
    Resp: Debug + ZeroCopySend + Copy + Default + 'static,
{
    /// Answers every pending request with `handler`, without blocking; returns how many.
    pub fn answer_pending(
        &self,
        mut handler: impl FnMut(&Req) -> Resp,
    ) -> Result<usize, MessageError> {
        let mut answered = 0;
        while let Some(request) = self
            .server
            .receive()
            .map_err(|source| MessageError::receive(&self.service, source))?
        {
            let response = handler(request.payload());
            request
                .send_copy(response)
                .map_err(|source| MessageError::send(&self.service, source))?;
            answered += 1;
        }
        if answered > 0 {
            self.response_notifier
                .notify_with_custom_event_id(events::DATA)
                .map_err(|source| MessageError::send(&self.service, source))?;
        }
        Ok(answered)
    }
}

impl<Req, Resp> CommandClient<Req, Resp>
where
    Req: Debug + ZeroCopySend + Copy + Default + 'static,
    Resp: Debug + ZeroCopySend + Copy + Default + 'static,
{
    /// Sends `request` and waits up to `timeout` for its answer. No server: an error at
    /// once, nothing sent.
    pub fn call(&self, request: Req, timeout: Duration) -> Result<Resp, MessageError> {
        if self.commands.dynamic_config().number_of_servers() == 0 {
            return Err(MessageError::NoServer {
                service: self.service.clone(),
            });
        }
        // Old wake-ups (answers to other clients) must not end this wait early.
        self.response_listener
            .try_wait(|_| {})
            .map_err(|source| MessageError::receive(&self.service, source))?;
        let pending = self
            .client
            .send_copy(request)
            .map_err(|source| MessageError::send(&self.service, source))?;
        self.request_notifier
            .notify_with_custom_event_id(events::DATA)
            .map_err(|source| MessageError::send(&self.service, source))?;
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(response) = pending
                .receive()
                .map_err(|source| MessageError::receive(&self.service, source))?
            {
                return Ok(*response.payload());
            }
            let remaining = deadline.saturating_duration_since(Instant::now());
            if remaining.is_zero() {
                return Err(MessageError::NoAnswer {
                    service: self.service.clone(),
                    after: timeout,
                });
            }
            // Responses to any client wake every client's listener; re-check ours.
            self.response_listener
                .timed_wait(|_| {}, remaining.min(Duration::from_millis(50)))
                .map_err(|source| MessageError::receive(&self.service, source))?;
        }
    }
}

/// Opens the services of one vservo instance.
#[derive(Debug)]
pub struct Services<'node> {
    node: &'node Node<ipc::Service>,
    namespace: String,
}

impl<'node> Services<'node> {
    pub fn new(node: &'node Node<ipc::Service>, namespace: &str) -> Self {
        Self {
            node,
            namespace: namespace.to_owned(),
        }
    }

    pub fn node(&self) -> &'node Node<ipc::Service> {
        self.node
    }

    /// `<namespace>/<name>`.
    pub fn full_name(&self, name: &str) -> String {
        format!("{}/{name}", self.namespace)
    }

    fn stream<P: Debug + IceoryxSend + ?Sized + 'static, H: Debug + ZeroCopySend + 'static>(
        &self,
        name: &str,
        qos: StreamQos,
        data: impl FnOnce(
            ServiceName,
        ) -> Result<
            publish_subscribe::PortFactory<ipc::Service, P, H>,
            iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError,
        >,
    ) -> Result<Stream<P, H>, MessageError> {
        let full = self.full_name(name);
        let data = data(service_name(&full)?)
            .map_err(|source| MessageError::service(&full, "publish-subscribe", source))?;
        let event = open_event(self.node, &full, qos.max_publishers, qos.max_subscribers)?;
        Ok(Stream {
            name: full,
            qos,
            data,
            event,
        })
    }

    /// Luma frames: `[u8]` payloads (`stride × height` bytes) behind a [`FrameHeader`].
    pub fn frames(&self) -> Result<Stream<[u8], FrameHeader>, MessageError> {
        let qos = FRAME_QOS;
        self.stream(names::FRAMES, qos, |name| {
            self.node
                .service_builder(&name)
                .publish_subscribe::<[u8]>()
                .user_header::<FrameHeader>()
                .history_size(qos.history)
                .subscriber_max_buffer_size(qos.buffer)
                .subscriber_max_borrowed_samples(qos.borrowed)
                .enable_safe_overflow(qos.safe_overflow)
                .max_publishers(qos.max_publishers)
                .max_subscribers(qos.max_subscribers)
                .max_nodes(qos.max_nodes)
                .open_or_create()
        })
    }

    fn state_stream<P: Debug + ZeroCopySend + 'static>(
        &self,
        name: &str,
    ) -> Result<Stream<P, ()>, MessageError> {
        let qos = STATE_QOS;
        self.stream(name, qos, |name| {
            self.node
                .service_builder(&name)
                .publish_subscribe::<P>()
                .history_size(qos.history)
                .subscriber_max_buffer_size(qos.buffer)
                .subscriber_max_borrowed_samples(qos.borrowed)
                .enable_safe_overflow(qos.safe_overflow)
                .max_publishers(qos.max_publishers)
                .max_subscribers(qos.max_subscribers)
                .max_nodes(qos.max_nodes)
                .open_or_create()
        })
    }

    /// Tracker features, one message per frame.
    pub fn features(&self) -> Result<Stream<TrackedFeatures, ()>, MessageError> {
        self.state_stream(names::FEATURES)
    }

    /// Tracker pose estimates, one message per frame.
    pub fn pose(&self) -> Result<Stream<PoseEstimate, ()>, MessageError> {
        self.state_stream(names::POSE)
    }

    /// Joint increments from the controller, one per frame.
    pub fn joint_setpoints(&self) -> Result<Stream<JointSetpoint, ()>, MessageError> {
        self.state_stream(names::JOINT_SETPOINTS)
    }

    /// Joint states from the joint driver, one per bus cycle.
    pub fn joint_states(&self) -> Result<Stream<JointState, ()>, MessageError> {
        self.state_stream(names::JOINT_STATES)
    }

    /// Commanded camera screws from the controller, one per frame.
    pub fn camera_velocity(&self) -> Result<Stream<CameraVelocity, ()>, MessageError> {
        self.state_stream(names::CAMERA_VELOCITY)
    }

    /// Ground truth of the simulated cell, one per cell cycle.
    pub fn sim_truth(&self) -> Result<Stream<SimTruth, ()>, MessageError> {
        self.state_stream(names::SIM_TRUTH)
    }

    fn command_service<Req, Resp>(
        &self,
        name: &str,
        responses: &str,
    ) -> Result<CommandService<Req, Resp>, MessageError>
    where
        Req: Debug + ZeroCopySend + Copy + Default + 'static,
        Resp: Debug + ZeroCopySend + Copy + Default + 'static,
    {
        let full = self.full_name(name);
        let commands = self
            .node
            .service_builder(&service_name(&full)?)
            .request_response::<Req, Resp>()
            .enable_safe_overflow_for_requests(false)
            .enable_safe_overflow_for_responses(false)
            .enable_fire_and_forget_requests(false)
            .max_active_requests_per_client(1)
            .max_response_buffer_size(1)
            .max_servers(1)
            .max_clients(OPERATOR_MAX_CLIENTS)
            .open_or_create()
            .map_err(|source| MessageError::service(&full, "request-response", source))?;
        let request_event = open_event(self.node, &full, OPERATOR_MAX_CLIENTS, 1)?;
        let responses = self.full_name(responses);
        let response_event = open_event(self.node, &responses, 1, OPERATOR_MAX_CLIENTS)?;
        Ok(CommandService {
            name: full,
            commands,
            request_event,
            response_event,
        })
    }

    /// The operator command service (server: the controller; clients: `vservoctl`).
    pub fn operator(&self) -> Result<OperatorService, MessageError> {
        self.command_service(names::OPERATOR, names::OPERATOR_RESPONSES)
    }

    /// The tracker's command service (server: the tracker; client: the controller).
    pub fn tracker_commands(&self) -> Result<TrackerService, MessageError> {
        self.command_service(names::TRACKER, names::TRACKER_RESPONSES)
    }

    /// The joint driver's command service (server: the joint driver; clients: `vservoctl`).
    pub fn joints_commands(&self) -> Result<JointsService, MessageError> {
        self.command_service(names::JOINTS, names::JOINTS_RESPONSES)
    }
}
