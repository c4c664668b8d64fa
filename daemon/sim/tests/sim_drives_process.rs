//! `vservo-sim-drives` on the shared-memory user-space bus: a master in this process brings
//! its drives up across the process boundary, moves them, and SIGTERM ends the drives
//! cleanly with their final positions reported.

#![allow(clippy::needless_range_loop)] // joint indices address parallel arrays

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use vservo_can::{ShmBusMember, bus_path};
use vservo_joints::MAX_JOINTS;
use vservo_joints::clock::MonotonicClock;
use vservo_joints::driver::{JointDriver, SetPoint, StreamState};
use vservo_joints::master::Master;
use vservo_test_support::{KillOnDrop, unique_name};

#[test]
fn simulated_drives_serve_a_master_in_another_process_on_the_user_bus() {
    let bus = unique_name("sim", "drives");
    let cell = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/cells/crs-a255.toml");
    let config = vservo_config::Cell::load(&cell, &[]).unwrap().joints;
    // Killed if the test fails half-way, so no orphan keeps the bus file.
    let mut drives = KillOnDrop(
        Command::new(env!("CARGO_BIN_EXE_vservo-sim-drives"))
            .arg("--cell")
            .arg(&cell)
            .args(["--interface", &format!("user:{bus}")])
            .stdout(Stdio::piped())
            .spawn()
            .expect("start vservo-sim-drives"),
    );
    let mut stdout = BufReader::new(drives.0.stdout.take().unwrap());
    let mut ready = String::new();
    stdout.read_line(&mut ready).unwrap();
    assert!(ready.contains("5 drives on user:"), "{ready:?}");

    let member = ShmBusMember::open(&bus).unwrap();
    let mut master = Master::bring_up(config.clone(), member, Box::new(MonotonicClock)).unwrap();
    master.run_until_enabled().unwrap();
    let mut driver = JointDriver::new(master);
    let start = driver.states().commanded;
    for joint in 0..config.joints.len() {
        let middle = 0.5 * (config.joints[joint].lower + config.joints[joint].upper);
        assert!((driver.states().position[joint] - middle).abs() < 1e-4);
    }
    // One 0.05 rad step over 20 cycles, then empty set points every cycle (as the visual
    // loop sends) while the command arrives and the servo lag settles.
    let moves = config.joints.len();
    for sequence in 1..=80 {
        let mut increments = [0.0; MAX_JOINTS];
        if sequence == 1 {
            increments[..moves].fill(0.05);
        }
        let capture_time_ns = driver.now_ns();
        driver.submit(SetPoint {
            session: 0,
            session_start_ns: 0,
            sequence,
            capture_time_ns,
            span_ns: if sequence == 1 {
                20 * config.cycle_ns()
            } else {
                0
            },
            increments,
        });
        driver.cycle().unwrap();
    }
    let states = *driver.states();
    assert_eq!(states.stream, StreamState::Fresh);
    assert_eq!(states.fault, None);
    for joint in 0..moves {
        let goal = start[joint] + 0.05;
        assert!(
            (states.commanded[joint] - goal).abs() < 1e-9,
            "joint {joint}"
        );
        assert!(
            (states.position[joint] - goal).abs() < 1e-4,
            "joint {joint}"
        );
    }
    drop(driver);

    let status = drives.terminate(Duration::from_secs(60)).status;
    let mut report = String::new();
    std::io::Read::read_to_string(&mut stdout, &mut report).unwrap();
    assert!(status.success(), "{status:?} {report}");
    assert_eq!(report.matches(" rad, ").count(), 5, "{report}");
    assert!(
        !bus_path(&bus).exists(),
        "the last member removed the bus file"
    );
}
