//! The CiA 402 drive state machine: states decoded from the statusword, commands encoded in
//! the controlword, and the statusword bits the master supervises.

/// Drive states (CiA 402 §6.2), decoded from the statusword.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum DriveState {
    #[default]
    NotReadyToSwitchOn,
    SwitchOnDisabled,
    ReadyToSwitchOn,
    SwitchedOn,
    OperationEnabled,
    QuickStopActive,
    FaultReactionActive,
    Fault,
    /// A bit pattern that is none of the above.
    Unknown,
}

/// Statusword bits beyond the state.
pub mod status {
    pub const FAULT: u16 = 1 << 3;
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    /// Set while *not* quick-stopping.
    pub const QUICK_STOP: u16 = 1 << 5;
    pub const WARNING: u16 = 1 << 7;
    pub const REMOTE: u16 = 1 << 9;
    pub const TARGET_REACHED: u16 = 1 << 10;
    /// CSP: the drive follows the target position.
    pub const FOLLOWING_TARGET: u16 = 1 << 12;
    /// CSP: following error.
    pub const FOLLOWING_ERROR: u16 = 1 << 13;
}

impl DriveState {
    pub fn from_statusword(word: u16) -> Self {
        match word & 0x4f {
            0x00 => return Self::NotReadyToSwitchOn,
            0x40 => return Self::SwitchOnDisabled,
            0x0f => return Self::FaultReactionActive,
            0x08 => return Self::Fault,
            _ => {}
        }
        match word & 0x6f {
            0x21 => Self::ReadyToSwitchOn,
            0x23 => Self::SwitchedOn,
            0x27 => Self::OperationEnabled,
            0x07 => Self::QuickStopActive,
            _ => Self::Unknown,
        }
    }

    /// The state bits of the statusword (with voltage enabled where it applies).
    pub fn statusword_bits(self) -> u16 {
        match self {
            Self::NotReadyToSwitchOn | Self::Unknown => 0x00,
            Self::SwitchOnDisabled => 0x40,
            Self::ReadyToSwitchOn => 0x21 | status::QUICK_STOP,
            Self::SwitchedOn => 0x23 | status::QUICK_STOP | status::VOLTAGE_ENABLED,
            Self::OperationEnabled => 0x27 | status::QUICK_STOP | status::VOLTAGE_ENABLED,
            Self::QuickStopActive => 0x07 | status::VOLTAGE_ENABLED,
            Self::FaultReactionActive => 0x0f,
            Self::Fault => 0x08,
        }
    }
}

/// Controlword commands (CiA 402 table 29).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    Shutdown,
    SwitchOn,
    EnableOperation,
    DisableVoltage,
    QuickStop,
    /// Bit 7 alone; a fault reset needs it rising, so the master sends `DisableVoltage` first.
    FaultReset,
}

impl Command {
    pub fn controlword(self) -> u16 {
        match self {
            Self::Shutdown => 0x06,
            Self::SwitchOn => 0x07,
            Self::EnableOperation => 0x0f,
            Self::DisableVoltage => 0x00,
            Self::QuickStop => 0x02,
            Self::FaultReset => 0x80,
        }
    }

    /// Decodes bits 0-3 (bit 7 is edge-triggered and handled by the drive separately).
    pub fn from_controlword(word: u16) -> Option<Self> {
        if word & 0x02 == 0 {
            Some(Self::DisableVoltage)
        } else if word & 0x06 == 0x02 {
            Some(Self::QuickStop)
        } else if word & 0x07 == 0x06 {
            Some(Self::Shutdown)
        } else if word & 0x0f == 0x07 {
            Some(Self::SwitchOn)
        } else if word & 0x0f == 0x0f {
            Some(Self::EnableOperation)
        } else {
            None
        }
    }
}

/// The next command on the way to Operation Enabled from `state`, or `None` when there.
/// `last` is the previous controlword, so a fault reset is sent as a rising edge.
pub fn next_enable_command(state: DriveState, last: u16) -> Option<Command> {
    match state {
        DriveState::OperationEnabled => None,
        DriveState::Fault | DriveState::FaultReactionActive => {
            if last & 0x80 == 0 {
                Some(Command::FaultReset)
            } else {
                Some(Command::DisableVoltage)
            }
        }
        DriveState::SwitchOnDisabled | DriveState::NotReadyToSwitchOn | DriveState::Unknown => {
            Some(Command::Shutdown)
        }
        DriveState::ReadyToSwitchOn => Some(Command::SwitchOn),
        DriveState::SwitchedOn => Some(Command::EnableOperation),
        DriveState::QuickStopActive => Some(Command::DisableVoltage),
    }
}

/// The next command on the way to Switched On (power stage ready, drive function disabled:
/// where the master waits for the operator's enable), or `None` when there. A drive in Fault
/// gets the fault-reset edge only when `reset` (the operator's fault reset); otherwise it is
/// left in Fault with bit 7 low.
pub fn next_switch_on_command(state: DriveState, last: u16, reset: bool) -> Option<Command> {
    match state {
        DriveState::SwitchedOn => None,
        // Disable Operation (transition 5) is the Switch On controlword.
        DriveState::OperationEnabled => Some(Command::SwitchOn),
        DriveState::Fault | DriveState::FaultReactionActive if !reset => {
            Some(Command::DisableVoltage)
        }
        _ => next_enable_command(state, last),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statusword_states_follow_the_spec_masks() {
        for (word, state) in [
            (0x0000, DriveState::NotReadyToSwitchOn),
            (0x0040, DriveState::SwitchOnDisabled),
            (0x0021, DriveState::ReadyToSwitchOn),
            (0x0023, DriveState::SwitchedOn),
            (0x0027, DriveState::OperationEnabled),
            (0x0007, DriveState::QuickStopActive),
            (0x000f, DriveState::FaultReactionActive),
            (0x0008, DriveState::Fault),
            (0x1637, DriveState::OperationEnabled),
            (0x0260, DriveState::SwitchOnDisabled),
        ] {
            assert_eq!(DriveState::from_statusword(word), state, "{word:#06x}");
        }
        for state in [
            DriveState::SwitchOnDisabled,
            DriveState::ReadyToSwitchOn,
            DriveState::SwitchedOn,
            DriveState::OperationEnabled,
            DriveState::QuickStopActive,
            DriveState::FaultReactionActive,
            DriveState::Fault,
        ] {
            assert_eq!(DriveState::from_statusword(state.statusword_bits()), state);
        }
    }

    #[test]
    fn controlword_commands_round_trip() {
        for command in [
            Command::Shutdown,
            Command::SwitchOn,
            Command::EnableOperation,
            Command::DisableVoltage,
            Command::QuickStop,
        ] {
            assert_eq!(
                Command::from_controlword(command.controlword()),
                Some(command)
            );
        }
    }

    #[test]
    fn enabling_walks_the_states_and_resets_faults_on_an_edge() {
        assert_eq!(
            next_enable_command(DriveState::Fault, 0x00),
            Some(Command::FaultReset)
        );
        assert_eq!(
            next_enable_command(DriveState::Fault, 0x80),
            Some(Command::DisableVoltage)
        );
        assert_eq!(
            next_enable_command(DriveState::SwitchOnDisabled, 0),
            Some(Command::Shutdown)
        );
        assert_eq!(
            next_enable_command(DriveState::SwitchedOn, 0),
            Some(Command::EnableOperation)
        );
        assert_eq!(next_enable_command(DriveState::OperationEnabled, 0), None);
    }

    #[test]
    fn switching_on_stops_before_enable_and_resets_faults_only_when_asked() {
        let towards = |state, reset| next_switch_on_command(state, 0x00, reset);
        assert_eq!(
            towards(DriveState::Fault, false),
            Some(Command::DisableVoltage)
        );
        assert_eq!(towards(DriveState::Fault, true), Some(Command::FaultReset));
        assert_eq!(
            towards(DriveState::SwitchOnDisabled, false),
            Some(Command::Shutdown)
        );
        assert_eq!(
            towards(DriveState::ReadyToSwitchOn, false),
            Some(Command::SwitchOn)
        );
        assert_eq!(towards(DriveState::SwitchedOn, false), None);
        assert_eq!(
            towards(DriveState::OperationEnabled, false),
            Some(Command::SwitchOn),
            "disable operation"
        );
    }
}
