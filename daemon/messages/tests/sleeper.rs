//! The allocation-free [`Sleeper`] against the iceoryx2 WaitSet: both sleep until data, a
//! signal or the deadline; the WaitSet allocates on every wake-up with a ready attachment
//! (measured here exactly), the Sleeper never. Own test binary: it installs the counting
//! allocator and sends SIGTERM to itself.

use std::time::{Duration, Instant};

use vservo_messages::{
    Activity, PoseEstimate, Services, Shutdown, Sleeper, Stamp, Wake, open_node, wait, waitset,
};
use vservo_test_support::{CountingAllocator, counting_bytes, unique_name};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn pose(sequence: u64) -> PoseEstimate {
    PoseEstimate {
        stamp: Stamp {
            sequence,
            capture_time_ns: sequence,
        },
        ..PoseEstimate::default()
    }
}

/// One test function: the SIGTERM at its end must not hit a sibling test's shutdown.
#[test]
fn the_sleeper_wakes_on_data_deadline_and_signal_without_allocating() {
    let (node, _) = open_node("messages-test-sleeper").unwrap();
    let namespace = unique_name("messages", "sleeper");
    let services = Services::new(&node, &namespace);
    let stream = services.pose().unwrap();
    let outlet = stream.outlet().unwrap();
    let inlet = stream.inlet().unwrap();
    let second = services.features().unwrap();
    let second_outlet = second.outlet().unwrap();
    let second_inlet = second.inlet().unwrap();
    let shutdown = Shutdown::install().unwrap();

    // The WaitSet, measured: 2 allocations per wake with one ready listener: 16 bytes for the
    // ready-descriptor vector (4 × i32), 24 for the (descriptor, deadline) vector (1 entry).
    let set = waitset().unwrap();
    let _data = set.attach_notification(&inlet.listener).unwrap();
    let _signal = set.attach_notification(&shutdown).unwrap();
    let _ = wait(&set, &[&inlet.listener], &shutdown, Duration::ZERO).unwrap();
    for k in 0..5 {
        outlet.send_copy(pose(k)).unwrap();
        let (wake, count, bytes) = counting_bytes(|| {
            wait(&set, &[&inlet.listener], &shutdown, Duration::from_secs(10)).unwrap()
        });
        assert!(matches!(wake, Wake::Notified(_)), "{wake:?}");
        assert_eq!((count, bytes), (2, 40), "WaitSet wake {k}");
        drop(inlet.subscriber.receive().unwrap().unwrap());
    }
    // A wake with no ready descriptor (the deadline) does not allocate.
    let (wake, count, _) = counting_bytes(|| {
        wait(
            &set,
            &[&inlet.listener],
            &shutdown,
            Duration::from_millis(5),
        )
        .unwrap()
    });
    assert_eq!((wake, count), (Wake::DeadlinePassed, 0));
    drop(_data);
    drop(_signal);
    drop(set);

    let mut sleeper = Sleeper::new(&shutdown);
    sleeper.attach(&inlet.listener).unwrap();
    sleeper.attach(&second_inlet.listener).unwrap();
    // Drain the notifier-created events.
    let _ = sleeper.wait(Duration::ZERO).unwrap();

    let start = Instant::now();
    assert_eq!(
        sleeper.wait(Duration::from_millis(30)).unwrap(),
        Wake::DeadlinePassed
    );
    assert!(start.elapsed() >= Duration::from_millis(30));

    for k in 0..20u64 {
        // Publishing loans a sample, and iceoryx2 0.10 allocates the loan's shared state
        // (an `Rc` of 48 bytes, iceoryx2-0.10.0 src/port/details/chunk_mut_shared_state.rs:102):
        // one allocation per sample sent, on every publisher. The first send on a stream also
        // connects to its subscribers (start-up, not counted here).
        let (_, count, bytes) = counting_bytes(|| {
            if k % 2 == 0 {
                outlet.send_copy(pose(k)).unwrap();
            } else {
                second_outlet
                    .send_copy(vservo_messages::TrackedFeatures::default())
                    .unwrap();
            }
        });
        if k > 1 {
            assert_eq!((count, bytes), (1, 48), "send {k}");
        }
        let (wake, count, bytes) = counting_bytes(|| {
            let wake = sleeper.wait(Duration::from_secs(10)).unwrap();
            if k % 2 == 0 {
                assert_eq!(
                    inlet.subscriber.receive().unwrap().unwrap().stamp.sequence,
                    k
                );
            } else {
                assert!(second_inlet.subscriber.receive().unwrap().is_some());
            }
            wake
        });
        assert!(
            matches!(wake, Wake::Notified(Activity { data: 1, .. })),
            "{wake:?}"
        );
        assert_eq!(
            (count, bytes),
            (0, 0),
            "Sleeper wake {k} (wait, drain, receive)"
        );
    }
    // Drained: the next wait sleeps until its deadline again.
    let (wake, count, _) = counting_bytes(|| sleeper.wait(Duration::from_millis(10)).unwrap());
    assert_eq!((wake, count), (Wake::DeadlinePassed, 0));

    // SIGTERM wakes it at once (the self-pipe is one of its descriptors).
    let pid = std::process::id();
    let signaller = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(100));
        // SAFETY: kill(2) on this process.
        unsafe { libc::kill(pid as i32, libc::SIGTERM) };
    });
    let start = Instant::now();
    assert_eq!(sleeper.wait(Duration::MAX).unwrap(), Wake::Shutdown);
    assert!(
        start.elapsed() < Duration::from_secs(5),
        "{:?}",
        start.elapsed()
    );
    signaller.join().unwrap();
}
