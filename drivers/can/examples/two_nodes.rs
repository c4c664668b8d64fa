//! Two nodes on a CAN bus through the `CanTransport` trait: the in-process user-space bus here;
//! `open_transport("vcan0")` (SocketCAN) or `open_transport("user:cell")` (the shared-memory
//! bus between processes) give the same trait.
//!
//!   cargo run -p vservo-can --example two_nodes

use std::time::Duration;

use vservo_can::{CanFrame, CanId, CanTransport, UserBus};

fn main() -> Result<(), vservo_can::CanError> {
    let bus = UserBus::new();
    let (mut master, mut drive) = (bus.join(), bus.join());
    // A SYNC (COB-ID 0x080, no data), as the joint driver's master sends every cycle.
    master.send(&CanFrame::data(CanId::standard(0x080)?, &[])?)?;
    let seen = drive.receive(Duration::from_millis(100))?;
    println!("the drive saw {seen:?}");
    Ok(())
}
