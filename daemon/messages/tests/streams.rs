//! The message layer in one process: a consumer sleeps until a sample's event or its
//! deadline, drains its listener, and a full queue drops the oldest sample (safe overflow)
//! without blocking the publisher.

use std::time::{Duration, Instant};

use vservo_messages::{
    Activity, PoseEstimate, STATE_QOS, Services, Shutdown, Stamp, Wake, open_node, wait, waitset,
};
use vservo_test_support::unique_name;

fn pose(sequence: u64) -> PoseEstimate {
    PoseEstimate {
        stamp: Stamp {
            sequence,
            capture_time_ns: 1_000 + sequence,
        },
        ..PoseEstimate::default()
    }
}

#[test]
fn a_consumer_wakes_on_data_and_on_its_deadline() {
    let (node, _) = open_node("messages-test-wake").unwrap();
    let services = Services::new(&node, &unique_name("messages", "wake"));
    let stream = services.pose().unwrap();
    assert_eq!(stream.qos(), STATE_QOS);
    let outlet = stream.outlet().unwrap();
    let inlet = stream.inlet().unwrap();
    let shutdown = Shutdown::install().unwrap();
    let waitset = waitset().unwrap();
    let _data = waitset.attach_notification(&inlet.listener).unwrap();
    let _signal = waitset.attach_notification(&shutdown).unwrap();

    // Nothing sent: the wait ends at its deadline, not before.
    let start = Instant::now();
    // The notifier's creation is an event too; drain it first.
    let _ = wait(&waitset, &[&inlet.listener], &shutdown, Duration::ZERO).unwrap();
    let start_sleep = Instant::now();
    assert_eq!(
        wait(
            &waitset,
            &[&inlet.listener],
            &shutdown,
            Duration::from_millis(50)
        )
        .unwrap(),
        Wake::DeadlinePassed
    );
    assert!(start_sleep.elapsed() >= Duration::from_millis(50));

    assert_eq!(outlet.send_copy(pose(1)).unwrap(), 1);
    let wake = wait(
        &waitset,
        &[&inlet.listener],
        &shutdown,
        Duration::from_secs(10),
    )
    .unwrap();
    assert!(
        matches!(wake, Wake::Notified(Activity { data: 1, .. })),
        "{wake:?}"
    );
    let sample = inlet.subscriber.receive().unwrap().unwrap();
    assert_eq!(sample.stamp, pose(1).stamp);
    drop(sample);
    // The listener was drained: the next wait sleeps again until its deadline.
    assert_eq!(
        wait(
            &waitset,
            &[&inlet.listener],
            &shutdown,
            Duration::from_millis(20)
        )
        .unwrap(),
        Wake::DeadlinePassed
    );
    assert!(start.elapsed() < Duration::from_secs(10));
}

#[test]
fn a_full_queue_drops_the_oldest_and_never_blocks_the_publisher() {
    let (node, _) = open_node("messages-test-overflow").unwrap();
    let services = Services::new(&node, &unique_name("messages", "overflow"));
    let stream = services.features().unwrap();
    let outlet = stream.outlet().unwrap();
    let inlet = stream.inlet().unwrap();
    let sent = STATE_QOS.buffer as u64 + 3;
    for sequence in 0..sent {
        let mut features = vservo_messages::TrackedFeatures::default();
        features.stamp.sequence = sequence;
        outlet.send_copy(features).unwrap();
    }
    let mut received = Vec::new();
    while let Some(sample) = inlet.subscriber.receive().unwrap() {
        received.push(sample.stamp.sequence);
    }
    // The newest `buffer` samples; the gap in sequence numbers shows the loss.
    let expected: Vec<u64> = (sent - STATE_QOS.buffer as u64..sent).collect();
    assert_eq!(received, expected);
}

#[test]
fn every_service_opens_with_one_set_of_settings_from_two_nodes() {
    let namespace = unique_name("messages", "services");
    let (first, _) = open_node("messages-test-a").unwrap();
    let (second, _) = open_node("messages-test-b").unwrap();
    for node in [&first, &second] {
        let services = Services::new(node, &namespace);
        services.frames().unwrap();
        services.features().unwrap();
        services.pose().unwrap();
        services.joint_setpoints().unwrap();
        services.joint_states().unwrap();
        services.operator().unwrap();
        services.tracker_commands().unwrap();
        services.camera_velocity().unwrap();
        services.sim_truth().unwrap();
    }
    let services = Services::new(&first, &namespace);
    assert_eq!(
        services.frames().unwrap().name(),
        format!("{namespace}/camera/frames")
    );
}

#[test]
fn invalid_names_are_typed_errors() {
    assert!(matches!(
        open_node(&"n".repeat(300)),
        Err(vservo_messages::MessageError::InvalidName { .. })
    ));
    let (node, _) = open_node("messages-test-names").unwrap();
    let services = Services::new(&node, "");
    // "/camera/frames" is a legal iceoryx2 name; an over-long one is not.
    let long = "x".repeat(300);
    let services_long = Services::new(&node, &long);
    assert!(services.frames().is_ok());
    let error = services_long.frames().unwrap_err();
    assert!(
        matches!(&error, vservo_messages::MessageError::InvalidName { name, .. } if name.starts_with("xxxx")),
        "{error}"
    );
}
