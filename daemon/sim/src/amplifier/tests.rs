use rand::{Rng, SeedableRng, rngs::StdRng};
use vservo_can::{CanId, UserBus};
use vservo_canopen::sdo::{self, Value};
use vservo_joints::clock::ManualClock;

use super::*;

const NODE: u8 = 3;

fn amplifier(bus: &UserBus) -> Amplifier<vservo_can::UserBusMember> {
    let config = AmplifierConfig {
        node_id: NODE,
        initial_position: 1234,
        servo: JointLag::new(0.02).unwrap(),
        following_window: 1000,
    };
    Amplifier::new(config, bus.join(), Arc::new(ManualClock::new(0))).unwrap()
}

fn answer(
    master: &mut vservo_can::UserBusMember,
    amp: &mut Amplifier<vservo_can::UserBusMember>,
    request: Request,
) -> Result<Response, sdo::SdoError> {
    master.send(&request.frame(NODE)).unwrap();
    amp.poll(Duration::ZERO).unwrap();
    loop {
        let frame = master.receive(Duration::from_secs(1)).unwrap().unwrap();
        if let Some(result) = sdo::match_response(&request, NODE, &frame) {
            return result;
        }
    }
}

#[test]
fn boots_and_answers_sdo_with_abort_codes() {
    let bus = UserBus::new();
    let mut master = bus.join();
    let mut amp = amplifier(&bus);
    let boot = master.receive(Duration::from_secs(1)).unwrap().unwrap();
    assert_eq!(nmt::decode_heartbeat(&boot), Some((NODE, NmtState::BootUp)));
    let read = answer(
        &mut master,
        &mut amp,
        Request::Read(Address::new(0x6064, 0)),
    );
    assert_eq!(
        read,
        Ok(Response::Read(Address::new(0x6064, 0), Value::i32(1234)))
    );
    let missing = answer(
        &mut master,
        &mut amp,
        Request::Read(Address::new(0x2345, 0)),
    );
    assert_eq!(
        missing,
        Err(sdo::SdoError::Aborted {
            address: Address::new(0x2345, 0),
            code: AbortCode::NO_OBJECT
        })
    );
    amp.injection().lock().unwrap().sdo_abort =
        Some((Address::new(0x6060, 0), AbortCode::DEVICE_STATE));
    let refused = answer(
        &mut master,
        &mut amp,
        Request::Write(Address::new(0x6060, 0), Value::i8(8)),
    );
    assert!(matches!(
        refused,
        Err(sdo::SdoError::Aborted {
            code: AbortCode::DEVICE_STATE,
            ..
        })
    ));
}

#[test]
fn arbitrary_frames_never_panic_nor_move_the_target() {
    let bus = UserBus::new();
    let mut noise = bus.join();
    let mut amp = amplifier(&bus);
    // Operational and enabled, as in a running cell, so every handler is reachable.
    amp.nmt = NmtState::Operational;
    amp.state = DriveState::OperationEnabled;
    let mut rng = StdRng::seed_from_u64(5);
    let own_rpdo = 0x200 + u16::from(NODE);
    let own_sdo = 0x600 + u16::from(NODE);
    for _ in 0..20_000 {
        let mut data = [0u8; 8];
        rng.fill(&mut data);
        let len = rng.random_range(0..=8);
        let id = match rng.random_range(0..4) {
            0 => CanId::Extended(rng.random_range(0..=0x1fff_ffff)),
            1 => CanId::Standard(own_rpdo),
            _ => CanId::Standard(rng.random_range(0..=0x7ff)),
        };
        let raw = id.raw() as u16;
        let is_target_write =
            matches!(id, CanId::Standard(_)) && ((raw == own_rpdo && len == 6) || raw == own_sdo);
        if is_target_write {
            continue;
        }
        let frame = if rng.random_bool(0.1) {
            CanFrame::remote(id, len as u8).unwrap()
        } else {
            CanFrame::data(id, &data[..len]).unwrap()
        };
        let before = amp.target();
        noise.send(&frame).unwrap();
        amp.poll(Duration::ZERO).unwrap();
        // An NMT reset or a quick stop may legitimately re-seed the target to the actual
        // position; nothing else may move it.
        assert!(
            amp.target() == before || amp.target() == amp.dictionary().actual,
            "{frame:?} moved the target from {before} to {}",
            amp.target()
        );
        while noise.receive(Duration::ZERO).unwrap().is_some() {}
    }
}

/// After a stall of the drive's thread, the master's heartbeat may wait in the queue behind
/// other frames: the consumer sees it before judging the master silent.
#[test]
fn a_heartbeat_queued_behind_other_frames_is_heard_before_the_consumer_judges() {
    const MASTER: u8 = 0x7f;
    let bus = UserBus::new();
    let mut master = bus.join();
    let clock = Arc::new(ManualClock::new(0));
    let config = AmplifierConfig {
        node_id: NODE,
        initial_position: 0,
        servo: JointLag::new(0.02).unwrap(),
        following_window: 1000,
    };
    let mut amp = Amplifier::new(config, bus.join(), clock.clone()).unwrap();
    let consumer = (u32::from(MASTER) << 16) | 100; // 100 ms
    assert!(
        answer(
            &mut master,
            &mut amp,
            Request::Write(Address::new(0x1016, 1), Value::u32(consumer)),
        )
        .is_ok()
    );
    master
        .send(&nmt::heartbeat_frame(MASTER, NmtState::Operational))
        .unwrap();
    amp.poll(Duration::ZERO).unwrap();
    // 150 ms without a poll; meanwhile another node's SDO request, then the master's heartbeat.
    clock.advance_ns(150_000_000);
    master
        .send(&Request::Read(Address::new(0x6064, 0)).frame(NODE + 1))
        .unwrap();
    master
        .send(&nmt::heartbeat_frame(MASTER, NmtState::Operational))
        .unwrap();
    amp.poll(Duration::ZERO).unwrap();
    assert!(
        !amp.status().master_lost,
        "the queued heartbeat was not heard"
    );
    // The master really falls silent: heard as lost.
    clock.advance_ns(150_000_000);
    amp.poll(Duration::ZERO).unwrap();
    assert!(amp.status().master_lost);
}
