//! Readiness through iceoryx2: a process is ready once the service it publishes exists with a
//! node of that very process attached — looked up in iceoryx2's shared-memory registry, with
//! no node or port of the launcher's own.

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use vservo_messages::iceoryx2;

/// Whether the publish-subscribe service `full_name` exists and a living node of process
/// `pid` is attached to it.
pub fn service_published_by(full_name: &str, pid: u32) -> bool {
    let Ok(name) = ServiceName::new(full_name) else {
        return false;
    };
    let Ok(config) = vservo_messages::ipc_config() else {
        return false;
    };
    let Ok(Some(details)) =
        ipc::Service::details(&name, config, MessagingPattern::PublishSubscribe)
    else {
        return false;
    };
    details.dynamic_details.is_some_and(|dynamic| {
        dynamic.nodes.iter().any(|node| match node {
            NodeState::Alive(view) => view
                .details()
                .as_ref()
                .is_some_and(|d| i64::from(d.process_id().value()) == i64::from(pid)),
            _ => false,
        })
    })
}

/// Whether `full_name` is a valid iceoryx2 service name.
pub(crate) fn valid_service_name(full_name: &str) -> bool {
    ServiceName::new(full_name).is_ok()
}
