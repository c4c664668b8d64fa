//! Joins a user-space CAN bus and answers every data frame with the same payload on the
//! identifier + 1, until a frame on 0x7ff arrives: a second process for the shared-memory
//! bus's cross-process test, and a quick way to see that a bus is alive.
//!
//!   vservo-canbus-echo <bus-name>

use std::process::ExitCode;
use std::time::Duration;

use vservo_can::{CanFrame, CanId, CanTransport, ShmBusMember};

const QUIT_ID: u16 = 0x7ff;

fn main() -> ExitCode {
    let Some(name) = std::env::args().nth(1) else {
        eprintln!("usage: vservo-canbus-echo <bus-name>");
        return ExitCode::FAILURE;
    };
    match echo(&name) {
        Ok(count) => {
            println!("vservo-canbus-echo: echoed {count}");
            ExitCode::SUCCESS
        }
        Err(error) => {
            eprintln!("vservo-canbus-echo: {error}");
            ExitCode::FAILURE
        }
    }
}

fn echo(name: &str) -> Result<u64, vservo_can::CanError> {
    let mut bus = ShmBusMember::open(name)?;
    println!("vservo-canbus-echo: joined {}", bus.path().display());
    let mut count = 0;
    loop {
        let Some(frame) = bus.receive(Duration::from_secs(30))? else {
            return Ok(count);
        };
        let CanFrame::Data {
            id: CanId::Standard(id),
            ..
        } = frame
        else {
            continue;
        };
        if id == QUIT_ID {
            return Ok(count);
        }
        let reply = CanFrame::data(CanId::standard((id + 1) & 0x7ff)?, frame.payload())?;
        bus.send(&reply)?;
        count += 1;
    }
}
