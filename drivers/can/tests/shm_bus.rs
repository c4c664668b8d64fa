//! The shared-memory user-space bus: the transport conformance suite (members in one
//! process), its ring behaviour, its file's life cycle, and a real second process.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use vservo_can::{CanFrame, CanId, CanTransport, RING_SLOTS, ShmBusMember, bus_path, conformance};
use vservo_test_support::{KillOnDrop, unique_name, wait_for_exit};

fn frame(id: u16, payload: &[u8]) -> CanFrame {
    CanFrame::data(CanId::Standard(id), payload).unwrap()
}

#[test]
fn shm_bus_passes_the_conformance_suite() {
    let name = unique_name("can", "conformance");
    conformance::run_all(|| ShmBusMember::open(&name).unwrap());
    assert!(
        !bus_path(&name).exists(),
        "the last member removed the file"
    );
}

#[test]
fn a_reader_a_whole_ring_behind_counts_the_lost_frames() {
    let name = unique_name("can", "lapped");
    let mut sender = ShmBusMember::open(&name).unwrap();
    let mut reader = ShmBusMember::open(&name).unwrap();
    let extra = 10u64;
    for i in 0..RING_SLOTS + extra {
        sender.send(&frame(0x100, &i.to_le_bytes())).unwrap();
    }
    let timeout = Duration::from_millis(1);
    let first = reader.receive(timeout).unwrap().unwrap();
    assert_eq!(first.payload(), &extra.to_le_bytes(), "the oldest survivor");
    assert_eq!(reader.dropped(), extra);
    let mut received = 1;
    while let Some(got) = reader.receive(timeout).unwrap() {
        assert_eq!(got.payload(), &(extra + received).to_le_bytes());
        received += 1;
    }
    assert_eq!(received, RING_SLOTS);
    assert_eq!(sender.dropped(), 0, "own frames are not losses");
}

#[test]
fn the_last_member_to_leave_removes_the_file() {
    let name = unique_name("can", "lifecycle");
    let first = ShmBusMember::open(&name).unwrap();
    let second = ShmBusMember::open(&name).unwrap();
    assert_eq!(first.members(), 2);
    drop(first);
    assert!(bus_path(&name).exists());
    assert_eq!(second.members(), 1);
    drop(second);
    assert!(!bus_path(&name).exists());
}

/// A `vservo-canbus-echo` member of bus `name` (killed if the test ends before it does).
fn echo(name: &str) -> KillOnDrop {
    let mut child = KillOnDrop(
        Command::new(env!("CARGO_BIN_EXE_vservo-canbus-echo"))
            .arg(name)
            .stdout(Stdio::piped())
            .spawn()
            .expect("start vservo-canbus-echo"),
    );
    let mut joined = String::new();
    BufReader::new(child.stdout.as_mut().unwrap())
        .read_line(&mut joined)
        .unwrap();
    assert!(joined.contains("joined"), "{joined:?}");
    child
}

fn finish(mut child: KillOnDrop) -> String {
    let exited = wait_for_exit(&mut child, Duration::from_secs(60));
    assert!(
        exited.status.success(),
        "{:?} {}",
        exited.status,
        exited.stdout
    );
    exited.stdout
}

/// Frames cross to another process and back, one at a time and in a burst, in order; a
/// third member in this process sees both directions, in one order.
#[test]
fn frames_cross_to_another_process_and_back_in_order() {
    let name = unique_name("can", "two-process");
    let mut parent = ShmBusMember::open(&name).unwrap();
    let mut listener = ShmBusMember::open(&name).unwrap();
    let child = echo(&name);
    let patience = Duration::from_secs(10);
    let paced = std::time::Instant::now();
    for i in 0..200u16 {
        let sent = frame(0x100, &i.to_le_bytes());
        parent.send(&sent).unwrap();
        let reply = parent.receive(patience).unwrap();
        assert_eq!(reply, Some(frame(0x101, &i.to_le_bytes())), "reply {i}");
    }
    // Not an assertion: printed for docs/joints.md (run with --nocapture).
    eprintln!("paced round trip: {:?} mean", paced.elapsed() / 200);
    let burst = 1500u16; // the listener reads last: all must fit the ring
    for i in 0..burst {
        parent.send(&frame(0x200, &i.to_le_bytes())).unwrap();
    }
    for i in 0..burst {
        let reply = parent.receive(patience).unwrap();
        assert_eq!(
            reply,
            Some(frame(0x201, &i.to_le_bytes())),
            "burst reply {i}"
        );
    }
    parent.send(&frame(0x7ff, &[])).unwrap();
    let out = finish(child);
    assert!(out.contains(&format!("echoed {}", 200 + burst)), "{out}");

    // The listener saw request, reply, request, reply... for the paced part.
    for i in 0..200u16 {
        assert_eq!(
            listener.receive(patience).unwrap(),
            Some(frame(0x100, &i.to_le_bytes()))
        );
        assert_eq!(
            listener.receive(patience).unwrap(),
            Some(frame(0x101, &i.to_le_bytes()))
        );
    }
    let mut requests = 0u16;
    let mut replies = 0u16;
    while let Some(got) = listener.receive(Duration::from_millis(50)).unwrap() {
        match got.id() {
            Some(CanId::Standard(0x200)) => {
                assert_eq!(got.payload(), &requests.to_le_bytes());
                requests += 1;
            }
            Some(CanId::Standard(0x201)) => {
                assert_eq!(got.payload(), &replies.to_le_bytes());
                assert!(replies < requests, "a reply before its request");
                replies += 1;
            }
            Some(CanId::Standard(0x7ff)) => break,
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!((requests, replies), (burst, burst));
    assert_eq!(listener.dropped(), 0);
    drop((parent, listener));
    assert!(!bus_path(&name).exists());
}

/// A member whose process died without leaving (here: killed) is purged: the file is reused
/// and removed when the last live member leaves.
#[test]
fn a_stale_file_of_a_killed_process_is_reused_and_removed() {
    let name = unique_name("can", "stale");
    let mut child = echo(&name);
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(
        bus_path(&name).exists(),
        "the killed member could not clean up"
    );
    let mut first = ShmBusMember::open(&name).unwrap();
    let mut second = ShmBusMember::open(&name).unwrap();
    assert_eq!(first.members(), 2, "the dead member was purged");
    first.send(&frame(0x10, &[1])).unwrap();
    assert_eq!(
        second.receive(Duration::from_secs(1)).unwrap(),
        Some(frame(0x10, &[1]))
    );
    drop((first, second));
    assert!(!bus_path(&name).exists());
}

#[global_allocator]
static ALLOCATOR: vservo_test_support::CountingAllocator = vservo_test_support::CountingAllocator;

#[test]
fn sending_and_receiving_do_not_allocate() {
    let name = unique_name("can", "no-alloc");
    let mut sender = ShmBusMember::open(&name).unwrap();
    let mut reader = ShmBusMember::open(&name).unwrap();
    let sent = frame(0x181, &[1, 2, 3, 4]);
    let (received, allocations) = vservo_test_support::counting(|| {
        let mut received = 0;
        for _ in 0..500 {
            sender.send(&sent).unwrap();
            if reader.receive(Duration::from_secs(1)).unwrap() == Some(sent) {
                received += 1;
            }
        }
        // The time-out path too.
        assert_eq!(reader.receive(Duration::from_millis(2)).unwrap(), None);
        received
    });
    assert_eq!(received, 500);
    assert_eq!(allocations, 0);
}
