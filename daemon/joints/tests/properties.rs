//! Property tests with seeded random inputs: the limiter never exceeds a limit, the frame
//! decoders and the SDO client never panic and accept only what is theirs, and arbitrary
//! frames on the bus never change the targets the master sends.

use vservo_joints_rig::scenarios;

use rand::{Rng, SeedableRng, rngs::StdRng};
use vservo_can::{CanFrame, CanId, CanTransport, UserBus};
use vservo_canopen::cob::Cob;
use vservo_canopen::nmt;
use vservo_canopen::pdo::{Emergency, Rpdo1, Tpdo1};
use vservo_canopen::sdo::{self, Address, Request, Value};
use vservo_joints::MAX_JOINTS;
use vservo_joints::driver::{SetPoint, Submitted};
use vservo_joints::motion::{Motion, MotionLimits};

fn wild_value(rng: &mut StdRng) -> f64 {
    match rng.random_range(0..10) {
        0 => f64::NAN,
        1 => f64::INFINITY,
        2 => -1e12,
        3 => 1e12,
        _ => rng.random_range(-5.0..5.0),
    }
}

#[test]
fn the_limiter_never_exceeds_velocity_acceleration_or_position_limits() {
    let mut rng = StdRng::seed_from_u64(1);
    for _ in 0..300 {
        let lower = rng.random_range(-3.0..0.0);
        let limits = MotionLimits {
            lower,
            upper: lower + rng.random_range(0.01..6.0),
            max_velocity: rng.random_range(0.1..25.0),
            max_acceleration: rng.random_range(0.5..200.0),
        };
        let dt = [0.001, 0.004, 0.01, 0.02][rng.random_range(0..4)];
        let mut motion = Motion {
            position: rng.random_range(limits.lower..=limits.upper),
            velocity: 0.0,
        };
        for _ in 0..400 {
            let before = motion;
            if rng.random_bool(0.8) {
                limits.step_towards(&mut motion, wild_value(&mut rng), dt);
            } else {
                limits.step_velocity(&mut motion, wild_value(&mut rng), dt);
            }
            let eps = 1e-9 * (1.0 + limits.max_velocity);
            assert!(motion.position >= limits.lower && motion.position <= limits.upper);
            assert!(
                motion.velocity.abs() <= limits.max_velocity + eps,
                "{limits:?}"
            );
            assert!(
                (motion.velocity - before.velocity).abs() <= limits.max_acceleration * dt + eps,
                "{limits:?} dt {dt}: {before:?} -> {motion:?}"
            );
            assert!(((motion.position - before.position) / dt - motion.velocity).abs() < eps);
        }
    }
}

fn random_frame(rng: &mut StdRng) -> CanFrame {
    let mut data = [0u8; 8];
    rng.fill(&mut data);
    let len = rng.random_range(0..=8);
    let id = if rng.random_bool(0.1) {
        CanId::Extended(rng.random_range(0..=0x1fff_ffff))
    } else {
        CanId::Standard(rng.random_range(0..=0x7ff))
    };
    match rng.random_range(0..10) {
        0 => CanFrame::remote(id, len as u8).unwrap(),
        _ => CanFrame::data(id, &data[..len]).unwrap(),
    }
}

#[test]
fn decoders_and_the_sdo_client_take_only_their_frames() {
    let mut rng = StdRng::seed_from_u64(2);
    let request = Request::Read(Address::new(0x6064, 0));
    for _ in 0..200_000 {
        let frame = random_frame(&mut rng);
        let cob = Cob::of(&frame);
        let _ = nmt::decode_command(&frame);
        if nmt::decode_heartbeat(&frame).is_some() {
            assert!(matches!(cob, Cob::Heartbeat(_)));
        }
        if Tpdo1::decode(&frame).is_some() || Rpdo1::decode(3, &frame).is_some() {
            assert_eq!(frame.dlc(), 6);
        }
        if let Some((node, _)) = Emergency::decode(&frame) {
            assert_eq!(cob, Cob::Emergency(node));
        }
        let _ = Request::decode(frame.payload());
        if sdo::match_response(&request, 5, &frame).is_some() {
            assert_eq!(cob, Cob::SdoResponse(5));
            assert_eq!(frame.payload()[1..4], [0x64, 0x60, 0]);
        }
    }
    // Near misses of a valid response: every single-bit corruption of the address or
    // identifier is rejected as not the answer.
    let answer = sdo::Response::Read(request.address(), Value::i32(77)).frame(5);
    let CanFrame::Data { data, .. } = answer else {
        unreachable!()
    };
    for bit in 8..32 {
        let mut corrupted = data;
        corrupted[bit / 8] ^= 1 << (bit % 8);
        let frame = CanFrame::data(CanId::Standard(0x585), &corrupted).unwrap();
        assert_eq!(sdo::match_response(&request, 5, &frame), None, "bit {bit}");
    }
    let other_node = CanFrame::data(CanId::Standard(0x586), &data).unwrap();
    assert_eq!(sdo::match_response(&request, 5, &other_node), None);
}

#[test]
fn arbitrary_frames_on_the_bus_never_change_the_targets_sent() {
    let bus = UserBus::new();
    let mut noise = bus.join();
    let mut monitor = bus.join();
    let (cell, mut driver) = scenarios::bring_up(scenarios::config("crs-a255.toml", 50), {
        let bus = bus.clone();
        move || bus.join()
    });
    while monitor
        .receive(std::time::Duration::ZERO)
        .unwrap()
        .is_some()
    {}
    let held: Vec<i32> = (0..cell.config.joints.len())
        .map(|j| cell.config.joints[j].to_counts(driver.states().commanded[j]))
        .collect();
    let mut rng = StdRng::seed_from_u64(3);
    let mut rpdos = 0;
    for _ in 0..150 {
        for _ in 0..rng.random_range(0..8) {
            let frame = random_frame(&mut rng);
            // RPDOs and SDO requests are commands to the drives, not inputs of the master.
            let raw = frame.id().map_or(0, CanId::raw);
            let command =
                !frame.id().is_some_and(CanId::is_extended) && matches!(raw & 0x780, 0x200 | 0x600);
            if !command {
                noise.send(&frame).unwrap();
            }
        }
        driver.cycle().unwrap();
        while let Some(frame) = monitor.receive(std::time::Duration::ZERO).unwrap() {
            if let Cob::Rpdo1(node) = Cob::of(&frame) {
                let rpdo = Rpdo1::decode(node, &frame).unwrap();
                let joint = usize::from(node - 1);
                assert_eq!(rpdo.target, held[joint], "node {node}");
                rpdos += 1;
            }
        }
    }
    assert!(rpdos >= 150 * held.len());
}

#[test]
fn no_set_point_stream_drives_a_command_beyond_the_limits() {
    let bus = UserBus::new();
    // Wild streams integrate into goals at the limits, so the joints reverse at full speed,
    // which the simulated servo lag follows with more than the configured following-error
    // window; a fault would freeze the command and end the test's reach, so widen it.
    let mut config = scenarios::config("crs-a255.toml", 500);
    for joint in &mut config.joints {
        joint.following_error_rad = 1.0;
    }
    let (cell, mut driver) = scenarios::bring_up(config, move || bus.join());
    let n = cell.config.joints.len();
    let dt = cell.config.cycle_s();
    let mut rng = StdRng::seed_from_u64(4);
    let mut previous = *driver.states();
    let mut refused = 0;
    let mut at_a_limit = false;
    // Each joint drives towards one end at 90 % of its velocity limit (plausible set points
    // that integrate into goals at the limits), flipping now and then; a third of the
    // set points carry a wild value on one joint instead.
    let mut direction = [1.0f64; MAX_JOINTS];
    for sequence in 1..=600u64 {
        if rng.random_bool(0.7) {
            let span_ns = cell.config.cycle_ns() * rng.random_range(1..4);
            let span_s = span_ns as f64 * 1e-9;
            let mut increments = [0.0; MAX_JOINTS];
            for joint in 0..n {
                if rng.random_bool(0.02) {
                    direction[joint] = -direction[joint];
                }
                increments[joint] =
                    direction[joint] * 0.9 * cell.config.joints[joint].max_velocity * span_s;
            }
            if rng.random_bool(0.3) {
                increments[rng.random_range(0..n)] = wild_value(&mut rng);
            }
            let capture_time_ns = driver.now_ns();
            let submitted = driver.submit(SetPoint {
                session: 0,
                session_start_ns: 0,
                sequence: rng.random_range(sequence.saturating_sub(3)..=sequence),
                capture_time_ns,
                span_ns,
                increments,
            });
            if submitted == Submitted::Refused {
                // Refused for cause: a non-finite increment or one beyond the velocity limit.
                let refusal = driver.refusal().expect("a refusal is reported");
                assert!(
                    !refusal.increment.is_finite() || refusal.increment.abs() > refusal.limit,
                    "{refusal:?}"
                );
                refused += 1;
                // Keep the stream going, so the rest of the run still exercises the limits.
                driver.resume();
            }
        }
        let states = *driver.cycle().unwrap();
        assert_eq!(states.fault, None, "cycle {sequence}");
        for joint in 0..n {
            let limits = &cell.config.joints[joint];
            let eps = 1e-9;
            assert!(states.commanded[joint] >= limits.lower);
            assert!(states.commanded[joint] <= limits.upper);
            let margin = 0.01 * (limits.upper - limits.lower);
            at_a_limit |= states.commanded[joint] < limits.lower + margin
                || states.commanded[joint] > limits.upper - margin;
            let step = states.commanded[joint] - previous.commanded[joint];
            assert!(step.abs() <= limits.max_velocity * dt + eps);
            let dv = states.velocity[joint] - previous.velocity[joint];
            assert!(dv.abs() <= limits.max_acceleration * dt + eps);
        }
        previous = states;
    }
    for (joint, amp) in cell.drives.amplifiers.iter().enumerate() {
        let limits = &cell.config.joints[joint];
        let status = amp.status();
        let step = limits.max_velocity * dt * limits.counts_per_rad.abs();
        assert!(
            f64::from(status.max_target_step) <= step + 1.0,
            "joint {joint}"
        );
        assert!(status.min_target >= limits.to_counts(limits.lower));
        assert!(status.max_target <= limits.to_counts(limits.upper));
        assert!(status.syncs > 600);
    }
    assert!(refused > 20, "wild values were refused: {refused}");
    assert!(at_a_limit, "the stream drove a joint to its limit");
}
