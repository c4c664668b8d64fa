//! The per-cycle path (set point in, RPDOs + SYNC out, TPDOs collected, supervision,
//! states refreshed) does not touch the heap.

use vservo_joints_rig::scenarios;

use vservo_can::UserBus;
use vservo_joints::MAX_JOINTS;

#[global_allocator]
static ALLOCATOR: vservo_test_support::CountingAllocator = vservo_test_support::CountingAllocator;

#[test]
fn a_cycle_does_not_allocate() {
    let bus = UserBus::new();
    let (cell, mut driver) =
        scenarios::bring_up(scenarios::config("crs-a465.toml", 500), move || bus.join());
    let mut goal = [0.0; MAX_JOINTS];
    goal[..cell.initial.len()].copy_from_slice(&cell.initial);
    for _ in 0..5 {
        scenarios::track(&mut driver, &goal);
    }
    let (states, allocations) = vservo_test_support::counting(|| {
        let mut states = *driver.states();
        for k in 0..200 {
            goal[0] = cell.initial[0] + 0.001 * f64::from(k);
            states = scenarios::track(&mut driver, &goal);
        }
        states
    });
    assert_eq!(states.fault, None);
    assert_eq!(allocations, 0, "heap allocations in 200 cycles");
}
