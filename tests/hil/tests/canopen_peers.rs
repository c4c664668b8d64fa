//! The joint master against CiA 402 drives we did not write the protocol of: python-canopen's
//! `LocalNode` (SDO server, NMT slave, heartbeat) with a small 402 state machine and CSP
//! model (tests/hil/peers/cia402_drive.py), one process per drive on vcan0 in the guest.
//! Python and python-canopen come from the venv `tests/hil/install-deps` makes
//! (`target/hil-peers`).

#![allow(clippy::needless_range_loop)] // joint indices address parallel arrays

use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStdout, Command, Stdio};

use vservo_can::SocketCanTransport;
use vservo_hil_tests::{BUS_A, exclusive_devices, peer_script, peers_python, require_can};
use vservo_joints::MAX_JOINTS;
use vservo_joints::clock::MonotonicClock;
use vservo_joints::config::JointsConfig;
use vservo_joints::driver::JointDriver;
use vservo_joints::master::{BringUpError, Master, MasterMode};
use vservo_joints_rig::scenarios;

/// Wall time for the TPDOs of one SYNC: generous, the TCG guest stalls for 70-150 ms and a
/// Python drive answers in milliseconds.
const WINDOW_MS: u64 = 1000;
const JOINTS: usize = 2;

/// The A255's first joints, with time-outs for a Python drive in a TCG guest.
fn config() -> JointsConfig {
    let mut config = scenarios::config("crs-a255.toml", WINDOW_MS);
    config.joints.truncate(JOINTS);
    config.heartbeat.master_producer_ms = 100;
    config.heartbeat.drive_producer_ms = 100;
    config.heartbeat.drive_consumer_ms = 3000;
    config.heartbeat.master_consumer_ms = 3000;
    config.timeouts.sdo_ms = 2000;
    config.timeouts.transition_ms = 2000;
    config.timeouts.boot_ms = 10_000;
    config.timeouts.missing_tpdo_cycles = 20;
    for joint in &mut config.joints {
        joint.following_error_timeout_ms = 2000;
    }
    config
}

/// One Python drive; its report (a JSON line) comes on SIGTERM.
struct PythonDrive {
    child: Child,
    stdout: BufReader<ChildStdout>,
}

impl PythonDrive {
    fn start(node: u8, position: i32, vendor: u32) -> Self {
        let mut child = Command::new(peers_python())
            .arg(peer_script("cia402_drive.py"))
            .args(["--channel", BUS_A, "--node", &node.to_string()])
            .args(["--position", &position.to_string()])
            .args(["--vendor", &format!("{vendor:#x}")])
            .stdout(Stdio::piped())
            .spawn()
            .expect("the Python drive starts");
        let mut stdout = BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        stdout.read_line(&mut line).unwrap();
        assert!(line.contains("ready"), "the Python drive said {line:?}");
        Self { child, stdout }
    }

    /// Stops the drive and returns its report.
    fn report(mut self) -> serde_json::Value {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let mut line = String::new();
        self.stdout.read_line(&mut line).unwrap();
        self.child.wait().unwrap();
        serde_json::from_str(&line).unwrap_or_else(|error| panic!("{error}: {line:?}"))
    }
}

impl Drop for PythonDrive {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn peers_master_drives_python_canopen_drives_in_csp() {
    if !require_can(BUS_A) {
        return;
    }
    let _devices = exclusive_devices();
    let config = config();
    // Far from zero: the power-on position is the drive's, not the master's.
    let initial: Vec<f64> = config
        .joints
        .iter()
        .map(|j| j.lower + 0.8 * (j.upper - j.lower))
        .collect();
    let drives: Vec<PythonDrive> = (0..JOINTS)
        .map(|j| {
            let cfg = &config.joints[j];
            PythonDrive::start(cfg.node_id, cfg.to_counts(initial[j]), 0xabc)
        })
        .collect();
    let bus = SocketCanTransport::open(BUS_A).unwrap();
    // No 0x6066, a late 0x6061, PDO 2-4 valid at power-on: brought up all the same.
    let mut master = Master::bring_up(config.clone(), bus, Box::new(MonotonicClock))
        .unwrap_or_else(|error| panic!("bring-up of the Python drives: {error}"));
    assert_eq!(
        master.mode(),
        MasterMode::Standby,
        "switched on, not enabled"
    );
    master
        .run_until_enabled()
        .unwrap_or_else(|error| panic!("enabling the Python drives: {error}"));
    let mut driver = JointDriver::new(master);
    for joint in 0..JOINTS {
        assert!(
            (driver.states().position[joint] - initial[joint]).abs() < 1e-4,
            "seeded from the drive's position"
        );
    }
    let mut goal = [0.0; MAX_JOINTS];
    goal[..JOINTS].copy_from_slice(&initial);
    let moves = [-0.2, 0.15];
    let cycles = 200;
    let mut faults = Vec::new();
    for k in 1..=cycles {
        let s = (k as f64 / 150.0).min(1.0);
        for joint in 0..JOINTS {
            goal[joint] =
                initial[joint] + moves[joint] * (1.0 - (std::f64::consts::PI * s).cos()) / 2.0;
        }
        if let Some(fault) = scenarios::track(&mut driver, &goal).fault {
            faults.push(fault);
        }
    }
    assert_eq!(faults.first(), None, "no fault against the Python drives");
    let states = *driver.states();
    // At rest: the power stages off.
    assert!(driver.disable_drives().unwrap(), "Shutdown followed");
    drop(driver);
    for (joint, drive) in drives.into_iter().enumerate() {
        let report = drive.report();
        eprintln!("python drive: {report}");
        let number = |key: &str| {
            report[key]
                .as_i64()
                .unwrap_or_else(|| panic!("{key}: {report}"))
        };
        let cfg = &config.joints[joint];
        let end = cfg.to_counts(initial[joint] + moves[joint]);
        assert!((number("actual") - i64::from(end)).abs() <= 1, "{report}");
        assert!(
            (states.position[joint] - (initial[joint] + moves[joint])).abs() < 1e-4,
            "the master read the Python drive's actual position"
        );
        assert_eq!(report["state"], "READY TO SWITCH ON", "{report}");
        let visited: Vec<&str> = report["states"]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(|s| s.as_str())
            .collect();
        assert!(visited.contains(&"OPERATION ENABLED"), "{report}");
        let syncs = number("syncs");
        assert!(syncs >= cycles, "{report}");
        // Every SYNC answered by exactly one TPDO1 (2-4 were disabled) and fed one RPDO1.
        assert_eq!(number("tpdos"), syncs, "{report}");
        assert!(number("rpdos") >= syncs, "{report}");
        let step = cfg.max_velocity * config.cycle_s() * cfg.counts_per_rad.abs();
        assert!(number("max_target_step") as f64 <= step + 1.0, "{report}");
        let node = u32::from(cfg.node_id);
        for (pdo, expected) in [
            ("rpdo1", 0x200 + node),
            ("tpdo1", 0x4000_0180 + node),
            ("rpdo2", 0x8000_0300 + node),
            ("tpdo2", 0xc000_0280 + node),
            ("rpdo4", 0x8000_0500 + node),
            ("tpdo4", 0xc000_0480 + node),
        ] {
            assert_eq!(report["cob_ids"][pdo], expected, "{pdo}: {report}");
        }
        assert_eq!(
            report["tpdo1_mapping"],
            serde_json::json!([0x6041_0010u32, 0x6064_0020u32]),
            "{report}"
        );
        assert_eq!(number("cycle_period_us"), i64::from(config.cycle_us()));
        assert_eq!(number("heartbeat_ms"), 100);
        assert_eq!(report["refused_writes"], serde_json::json!([]), "{report}");
    }
}

#[test]
fn peers_master_refuses_a_python_drive_of_another_identity() {
    if !require_can(BUS_A) {
        return;
    }
    let _devices = exclusive_devices();
    let mut config = config();
    config.joints.truncate(1);
    let profile = vservo_config::drives::DriveProfile {
        vendor_id: Some(0xabc),
        product_code: Some(0x402),
        ..Default::default()
    };
    config.profiles.insert("python".into(), profile.clone());
    config.joints[0].profile_name = Some("python".into());
    config.joints[0].profile = profile;
    let cfg = &config.joints[0];
    let position = cfg.to_counts(0.5 * (cfg.lower + cfg.upper));
    // The right drive: brought up.
    let drive = PythonDrive::start(cfg.node_id, position, 0xabc);
    let bus = SocketCanTransport::open(BUS_A).unwrap();
    let master = Master::bring_up(config.clone(), bus, Box::new(MonotonicClock)).unwrap();
    drop(master);
    drive.report();
    // Another vendor's drive on the node id: refused, both identities named.
    let drive = PythonDrive::start(cfg.node_id, position, 0xdef);
    let bus = SocketCanTransport::open(BUS_A).unwrap();
    let error = Master::bring_up(config, bus, Box::new(MonotonicClock)).unwrap_err();
    let report = drive.report();
    let text = error.to_string();
    assert!(
        matches!(error, BringUpError::WrongIdentity { .. }),
        "{text}"
    );
    assert!(
        text.contains("0x00000def") && text.contains("0x00000abc"),
        "{text}"
    );
    assert_eq!(
        report["states"],
        serde_json::json!(["SWITCH ON DISABLED"]),
        "never enabled: {report}"
    );
}

#[test]
fn peers_python_canopen_master_drives_the_simulated_drive_in_csp() {
    if !require_can(BUS_A) {
        return;
    }
    let _devices = exclusive_devices();
    let mut config = config();
    config.joints.truncate(1);
    let cfg = config.joints[0].clone();
    let initial = [cfg.lower + 0.3 * (cfg.upper - cfg.lower)];
    let drives = vservo_sim::amplifier::cell::SimulatedJoints::spawn(
        &config,
        &initial,
        vservo_math::robot::JointLag::new(0.02).unwrap(),
        std::sync::Arc::new(MonotonicClock),
        || SocketCanTransport::open(BUS_A),
    )
    .unwrap();
    let counts = 20_000;
    let output = Command::new(peers_python())
        .arg(peer_script("cia402_master.py"))
        .args(["--channel", BUS_A, "--node", &cfg.node_id.to_string()])
        .args(["--move", &counts.to_string(), "--steps", "100"])
        .output()
        .expect("the Python master runs");
    let line = String::from_utf8_lossy(&output.stdout);
    eprintln!("python master: {line}");
    let report: serde_json::Value = serde_json::from_str(line.trim()).unwrap_or_else(|error| {
        panic!(
            "{error}: {line} {}",
            String::from_utf8_lossy(&output.stderr)
        )
    });
    assert_eq!(report.get("error"), None, "{report}");
    // The identity and device type a strict CiA 301 master reads first.
    assert_eq!(
        report["vendor"],
        vservo_sim::amplifier::VENDOR_ID,
        "{report}"
    );
    assert_eq!(report["product"], vservo_sim::amplifier::PRODUCT_CODE);
    assert_eq!(report["device_type"].as_u64().unwrap() & 0xffff, 402);
    assert_eq!(report["op_mode"], "CYCLIC SYNCHRONOUS POSITION");
    assert_eq!(
        report["states"],
        serde_json::json!([
            "READY TO SWITCH ON",
            "SWITCHED ON",
            "OPERATION ENABLED",
            "SWITCH ON DISABLED"
        ]),
        "{report}"
    );
    let start = report["start"].as_i64().unwrap();
    assert_eq!(start, i64::from(cfg.to_counts(initial[0])));
    let actual = report["actual"].as_i64().unwrap();
    assert!(
        (actual - (start + counts)).abs() <= 20,
        "the drive followed python-canopen's CSP targets: {report}"
    );
    let status = drives.amplifiers[0].status();
    assert_eq!(i64::from(status.target), start + counts);
    assert!(status.syncs >= 100, "{status:?}");
    assert!(
        status.max_target_step <= (counts / 100 + 1) as u32,
        "{status:?}"
    );
}
