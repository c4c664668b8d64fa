//! The transport conformance suite (vservo_can::conformance) on SocketCAN, on vcan1 in the
//! guest, directly and through `open_transport` (what the processes use); the same checks
//! run on the user-space buses on the host.

use vservo_can::{SocketCanTransport, Transport, conformance, open_transport};
use vservo_hil_tests::{BUS_B, exclusive_devices, require_can};

#[test]
fn socketcan_passes_the_conformance_suite() {
    if !require_can(BUS_B) {
        return;
    }
    let _devices = exclusive_devices();
    conformance::run_all(|| SocketCanTransport::open(BUS_B).unwrap());
}

#[test]
fn open_transport_picks_socketcan_and_passes_the_conformance_suite() {
    if !require_can(BUS_B) {
        return;
    }
    let _devices = exclusive_devices();
    conformance::run_all(|| {
        let transport = open_transport(BUS_B).unwrap();
        assert!(matches!(transport, Transport::SocketCan(_)));
        transport
    });
}
