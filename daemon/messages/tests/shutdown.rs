//! SIGTERM wakes a consumer asleep in a WaitSet at once (own test binary: the signal goes
//! to the whole process).

use std::time::{Duration, Instant};

use vservo_messages::{Services, Shutdown, Wake, open_node, wait, waitset};
use vservo_test_support::unique_name;

#[test]
fn sigterm_wakes_a_sleeping_consumer_at_once() {
    let (node, _) = open_node("messages-test-shutdown").unwrap();
    let namespace = unique_name("messages", "shutdown");
    let services = Services::new(&node, &namespace);
    let stream = services.joint_states().unwrap();
    let inlet = stream.inlet().unwrap();
    let shutdown = Shutdown::install().unwrap();
    let waitset = waitset().unwrap();
    let _data = waitset.attach_notification(&inlet.listener).unwrap();
    let _signal = waitset.attach_notification(&shutdown).unwrap();
    assert!(!shutdown.requested());

    let pid = std::process::id();
    let signaller = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(100));
        // SAFETY: kill(2) on this process.
        unsafe { libc::kill(pid as i32, libc::SIGTERM) };
    });
    let start = Instant::now();
    let wake = wait(
        &waitset,
        &[&inlet.listener],
        &shutdown,
        Duration::from_secs(30),
    )
    .unwrap();
    assert_eq!(wake, Wake::Shutdown);
    assert!(
        start.elapsed() < Duration::from_secs(5),
        "{:?}",
        start.elapsed()
    );
    assert!(shutdown.requested());
    signaller.join().unwrap();
}
