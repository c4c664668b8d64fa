//! After start, the controller's per-frame work does not touch the heap: servoing under each
//! law, a controlled stop, holding, the timer ticks, and a status request. A counting global
//! allocator proves it.

mod common;

use common::{Cell, request, shipped_config};
use vservo_controller::{Command, Controller};
use vservo_math::servo::LawKind;
use vservo_messages::{ControllerState, OperatorCommand, TrackingState};
use vservo_test_support::counting;

vservo_test_support::count_allocations!();

#[test]
fn steps_do_not_allocate() {
    let config = shipped_config();
    for law in [LawKind::Pbvs, LawKind::Ibvs, LawKind::Hvs] {
        let mut controller = Controller::new(config.clone());
        controller.start();
        let mut cell = Cell::at_start(&config);
        cell.cycle(&mut controller);
        controller
            .command(Command::Start(Some(law)), cell.now_ns)
            .unwrap();
        cell.cycle(&mut controller);
        let ((), servoing) = counting(|| {
            for _ in 0..150 {
                cell.cycle(&mut controller);
            }
        });
        assert_eq!(controller.state(), ControllerState::Servoing);
        assert_eq!(servoing, 0, "{law:?}: servoing allocated {servoing} times");

        // Lost features: the stop transition, the ramp and holding.
        cell.tracking_state = TrackingState::Lost;
        let ((), stopping) = counting(|| {
            for _ in 0..40 {
                cell.cycle(&mut controller);
            }
        });
        assert_eq!(controller.state(), ControllerState::Holding);
        assert_eq!(stopping, 0, "{law:?}: stopping allocated {stopping} times");

        let status = request(OperatorCommand::Status);
        let (response, answering) = counting(|| {
            let _ = controller.tick(cell.now_ns + 1_000_000_000);
            controller.handle_request(&status, cell.now_ns)
        });
        assert_eq!(response.accepted, 1);
        assert_eq!(
            answering, 0,
            "{law:?}: tick and status allocated {answering} times"
        );
    }
}
