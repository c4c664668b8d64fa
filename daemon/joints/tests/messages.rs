//! The wire-level drive codes the message crate gives readers that do not speak CANopen
//! (`vservoctl status`) agree with the master's own decoding.

use vservo_canopen::state::DriveState;
use vservo_messages::drive_state_name;

fn name(state: DriveState) -> &'static str {
    match state {
        DriveState::NotReadyToSwitchOn => "not ready to switch on",
        DriveState::SwitchOnDisabled => "switch on disabled",
        DriveState::ReadyToSwitchOn => "ready to switch on",
        DriveState::SwitchedOn => "switched on",
        DriveState::OperationEnabled => "operation enabled",
        DriveState::QuickStopActive => "quick stop active",
        DriveState::FaultReactionActive => "fault reaction active",
        DriveState::Fault => "fault",
        DriveState::Unknown => "unknown",
    }
}

#[test]
fn the_message_crate_names_every_statusword_as_the_master_decodes_it() {
    for word in 0..=u16::MAX {
        assert_eq!(
            drive_state_name(word),
            name(DriveState::from_statusword(word)),
            "statusword {word:#06x}"
        );
    }
}
