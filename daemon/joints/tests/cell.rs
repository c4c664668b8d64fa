//! The cell scenarios on the user-space bus (the same ones run on vcan in the HIL guest).

use vservo_joints_rig::scenarios;

use vservo_can::UserBus;

const WINDOW_MS: u64 = 500;

fn bus() -> impl FnMut() -> vservo_can::UserBusMember + Clone + 'static {
    let bus = UserBus::new();
    move || bus.join()
}

#[test]
fn brings_up_five_drives() {
    scenarios::brings_up_every_drive("crs-a255.toml", WINDOW_MS, bus());
}

#[test]
fn brings_up_six_drives() {
    scenarios::brings_up_every_drive("crs-a465.toml", WINDOW_MS, bus());
}

#[test]
fn follows_a_trajectory_with_five_drives() {
    scenarios::follows_a_trajectory("crs-a255.toml", WINDOW_MS, bus());
}

#[test]
fn follows_a_trajectory_with_six_drives() {
    scenarios::follows_a_trajectory("crs-a465.toml", WINDOW_MS, bus());
}

#[test]
fn detects_injected_faults_and_recovers() {
    scenarios::detects_injected_faults_and_recovers("crs-a465.toml", WINDOW_MS, bus());
}

#[test]
fn detects_a_following_error() {
    scenarios::detects_a_following_error("crs-a255.toml", WINDOW_MS, bus());
}

#[test]
fn bring_up_reports_refusals() {
    scenarios::bring_up_reports_refusals("crs-a255.toml", WINDOW_MS, bus());
}

#[test]
fn drives_stop_when_the_master_falls_silent() {
    scenarios::drives_stop_when_the_master_falls_silent("crs-a465.toml", WINDOW_MS, bus());
}

#[test]
fn a_stream_of_increments_is_applied_in_full() {
    scenarios::a_stream_of_increments_is_applied_in_full("crs-a465.toml", WINDOW_MS, bus());
}

#[test]
fn a_hold_drops_the_rest_of_the_goal() {
    scenarios::a_hold_drops_the_rest_of_the_goal("crs-a255.toml", WINDOW_MS, bus());
}

#[test]
fn stale_stream_holds_then_stops() {
    scenarios::stale_stream_holds_then_stops("crs-a255.toml", WINDOW_MS, bus());
}

#[test]
fn quick_stop_by_controlword() {
    scenarios::quick_stop_by_controlword("crs-a255.toml", WINDOW_MS, bus());
}

#[test]
fn late_answers_count_once_per_cycle() {
    scenarios::late_answers_count_once_per_cycle("crs-a465.toml", 50, bus());
}

#[test]
fn answers_queued_while_the_master_stalled_count() {
    scenarios::answers_queued_while_the_master_stalled_count("crs-a465.toml", 50, bus());
}

#[test]
fn a_set_point_is_spread_over_its_span() {
    scenarios::a_set_point_is_spread_over_its_span("crs-a255.toml", WINDOW_MS, bus());
}

#[test]
fn an_implausible_set_point_is_refused_and_the_arm_stops() {
    scenarios::an_implausible_set_point_is_refused_and_the_arm_stops(
        "crs-a465.toml",
        WINDOW_MS,
        bus(),
    );
}

#[test]
fn bring_up_configures_real_drives() {
    scenarios::bring_up_configures_real_drives("crs-a255.toml", WINDOW_MS, bus());
}

#[test]
fn a_restarted_driver_leaves_a_faulted_drive_disabled() {
    scenarios::a_restarted_driver_leaves_a_faulted_drive_disabled(
        "crs-a255.toml",
        WINDOW_MS,
        bus(),
    );
}

#[test]
fn disable_stops_and_returns_to_standby() {
    scenarios::disable_stops_and_returns_to_standby("crs-a255.toml", WINDOW_MS, bus());
}

#[test]
fn bus_errors_are_seen_and_bus_off_faults() {
    scenarios::bus_errors_are_seen_and_bus_off_faults("crs-a255.toml", WINDOW_MS, bus());
}

#[test]
fn a_full_transmit_queue_drops_frames_then_faults() {
    scenarios::a_full_transmit_queue_drops_frames_then_faults("crs-a255.toml", WINDOW_MS, bus());
}

#[test]
fn a_foreign_master_faults() {
    scenarios::a_foreign_master_faults("crs-a255.toml", WINDOW_MS, bus());
}

#[test]
fn homing_references_the_joints_before_they_may_servo() {
    scenarios::homing_references_the_joints_before_they_may_servo(
        "crs-a255.toml",
        WINDOW_MS,
        bus(),
    );
}

#[test]
fn a_rebooted_drive_is_configured_again_by_the_fault_reset() {
    scenarios::a_rebooted_drive_is_configured_again_by_the_fault_reset(
        "crs-a255.toml",
        WINDOW_MS,
        bus(),
    );
}
