//! Request-response command services: a client gets its own answer, a missing server is an
//! error before anything is sent, and a server that does not answer is a time-out.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use vservo_messages::{
    MessageError, Services, Text, TrackerCommand, TrackerRequest, TrackerResponse, open_node,
};
use vservo_test_support::unique_name;

fn teach() -> TrackerRequest {
    TrackerRequest {
        command: TrackerCommand::Teach as u32,
        reserved: 0,
    }
}

#[test]
fn a_client_gets_the_answer_to_its_own_request() {
    let namespace = unique_name("messages", "answer");
    let ready = Arc::new(AtomicBool::new(false));
    let done = Arc::new(AtomicBool::new(false));
    let server_thread = {
        let (namespace, ready, done) = (namespace.clone(), ready.clone(), done.clone());
        std::thread::spawn(move || {
            let (node, _) = open_node("commands-test-server").unwrap();
            let services = Services::new(&node, &namespace);
            let server = services.tracker_commands().unwrap().server().unwrap();
            ready.store(true, Ordering::SeqCst);
            let mut answered = 0;
            while !done.load(Ordering::SeqCst) {
                answered += server
                    .answer_pending(|request| TrackerResponse {
                        accepted: 1,
                        reason: Text::new(&format!("command {}", request.command)),
                        ..TrackerResponse::default()
                    })
                    .unwrap();
                std::thread::sleep(Duration::from_millis(1));
            }
            answered
        })
    };
    while !ready.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(1));
    }
    let (node, _) = open_node("commands-test-client").unwrap();
    let services = Services::new(&node, &namespace);
    let service = services.tracker_commands().unwrap();
    assert!(service.has_server());
    let client = service.client().unwrap();
    for _ in 0..3 {
        let response = client.call(teach(), Duration::from_secs(5)).unwrap();
        assert_eq!(response.accepted, 1);
        assert_eq!(response.reason.as_str(), "command 1");
    }
    done.store(true, Ordering::SeqCst);
    assert_eq!(server_thread.join().unwrap(), 3);
}

#[test]
fn no_server_is_an_error_at_once_and_a_silent_server_a_time_out() {
    let namespace = unique_name("messages", "absent");
    let (node, _) = open_node("commands-test-absent").unwrap();
    let services = Services::new(&node, &namespace);
    let service = services.tracker_commands().unwrap();
    let client = service.client().unwrap();
    let error = client.call(teach(), Duration::from_secs(5)).unwrap_err();
    assert!(matches!(error, MessageError::NoServer { .. }), "{error}");
    assert!(error.to_string().contains("tracker/commands"), "{error}");

    let _silent = service.server().unwrap();
    let error = client
        .call(teach(), Duration::from_millis(100))
        .unwrap_err();
    assert!(matches!(error, MessageError::NoAnswer { .. }), "{error}");
}
