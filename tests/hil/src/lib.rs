//! Shared pieces of the hardware-in-the-loop tests: the check that the kernel interfaces are
//! there, helpers to drive can-utils, and the frame message exchanged over iceoryx2.
//!
//! The tests normally run inside the QEMU guest started by `tests/hil/run-suite`, where
//! vcan0/vcan1 and vivid's /dev/video0 exist. On a host that has them (real SocketCAN/V4L2)
//! they run directly. Elsewhere they fail with a pointer to the bench, unless
//! `VSERVO_HIL_SKIP=1` says the bench is deliberately not wanted (e.g. a plain
//! `cargo test --workspace` on a kernel without CAN and V4L2).

pub mod candump_log;
pub mod frames;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};

use iceoryx2::prelude::{Node, ZeroCopySend, ipc};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

/// The Python of the venv with python-canopen and python-can (`tests/hil/install-deps` makes
/// it, `target/hil-peers`): the CiA 402 peers and the candump decoder we did not write.
pub fn peers_python() -> PathBuf {
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/hil-peers/bin/python3");
    assert!(
        venv.exists(),
        "{} is missing: tests/hil/install-deps makes it (python-canopen from PyPI)",
        venv.display()
    );
    venv
}

/// A script of `tests/hil/peers/`.
pub fn peer_script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("peers")
        .join(name)
}

/// Environment variable that turns the HIL tests into no-ops on a machine without the bench.
pub const SKIP_VARIABLE: &str = "VSERVO_HIL_SKIP";

/// The CAN interfaces the guest brings up.
/// The guest's speed factor F that `guest-suite` measured at boot (its probe against the
/// factor-1 reference), as one of [`SPEED_STEPS`]: 1 when a test is run by hand. Tests whose
/// figures are rates of the guest (the cell's rate, a bus cycle the guest must keep) run F
/// times slower and stretch their time-outs by F, so a slow guest sees the same cycles.
pub fn speed_factor() -> f64 {
    let measured = std::env::var("VSERVO_HIL_SPEED_FACTOR")
        .ok()
        .and_then(|f| f.parse::<f64>().ok())
        .filter(|f| f.is_finite())
        .unwrap_or(1.0);
    SPEED_STEPS
        .into_iter()
        .find(|&step| step >= measured)
        .unwrap_or(SPEED_STEPS[SPEED_STEPS.len() - 1])
}

/// The factors the guest's rates slow down by: the shipped 100 Hz divided by 10 F must be a
/// whole number of frames per second and of milliseconds per cycle (`guest-suite` rounds its
/// factor up to the same steps).
pub const SPEED_STEPS: [f64; 4] = [1.0, 2.0, 2.5, 5.0];

pub const BUS_A: &str = "vcan0";
pub const BUS_B: &str = "vcan1";

fn bench_unwanted() -> bool {
    std::env::var(SKIP_VARIABLE).is_ok_and(|value| value == "1")
}

/// Whether a test needing `what` (found at `present`) should run. Returns false only when
/// the resource is missing and the bench was explicitly declined; panics otherwise, so a
/// missing bench never passes silently.
pub fn require(what: &str, present: bool) -> bool {
    if present {
        return true;
    }
    if bench_unwanted() {
        eprintln!("{what} is missing and {SKIP_VARIABLE}=1: not running this HIL test");
        return false;
    }
    panic!(
        "{what} is missing: this kernel lacks it. Run the HIL tests in the QEMU bench \
         (tests/hil/run-suite, or tests/hil/vm-run <test binary>), load vcan/vivid on a kernel \
         that has them, or set {SKIP_VARIABLE}=1 to skip them deliberately"
    );
}

/// Serialises the tests of one test binary that use the shared buses or the camera, so a
/// plain `cargo test` (parallel threads) behaves like the bench's `--test-threads=1`:
/// a test counting frames must not see another test's traffic.
pub fn exclusive_devices() -> std::sync::MutexGuard<'static, ()> {
    static DEVICES: std::sync::Mutex<()> = std::sync::Mutex::new(());
    // A failed test poisons the lock; the devices are still fine for the next one.
    DEVICES
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Whether the CAN interface exists (see [`require`]).
pub fn require_can(interface: &str) -> bool {
    require(
        &format!("CAN interface {interface}"),
        Path::new("/sys/class/net").join(interface).exists(),
    )
}

/// Whether a V4L2 device exists (see [`require`]).
pub fn require_video(device: &str) -> bool {
    require(
        &format!("video device {device}"),
        Path::new(device).exists(),
    )
}

/// The first vivid node whose name ends in `suffix` (e.g. "vid-cap", "vid-out").
pub fn vivid_node(suffix: &str) -> Option<PathBuf> {
    let mut nodes: Vec<_> = std::fs::read_dir("/sys/class/video4linux")
        .ok()?
        .filter_map(Result::ok)
        .filter(|entry| entry.file_name().to_string_lossy().starts_with("video"))
        .collect();
    nodes.sort_by_key(|entry| entry.file_name());
    nodes.into_iter().find_map(|entry| {
        let name = std::fs::read_to_string(entry.path().join("name")).ok()?;
        name.trim()
            .ends_with(suffix)
            .then(|| Path::new("/dev").join(entry.file_name()))
    })
}

/// Errors of the helpers around external tools.
#[derive(Debug, thiserror::Error)]
pub enum ToolError {
    #[error("cannot start {tool} (is can-utils installed?)")]
    Spawn {
        tool: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("{tool} ended before printing the expected line")]
    EndedEarly { tool: &'static str },
    #[error("reading {tool}'s output failed")]
    Read {
        tool: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("candump never logged the marker {id:03X}#5A")]
    MarkerNotLogged { id: u16 },
    #[error("candump's socket dropped {frames} frames: the log is incomplete")]
    CandumpDropped { frames: u64 },
    #[error("the marker socket failed")]
    Bus(#[source] vservo_can::CanError),
    #[error("{tool} failed with {status}")]
    Failed {
        tool: &'static str,
        status: std::process::ExitStatus,
    },
}

/// A running `candump -L` whose lines are read as they come.
pub struct Candump {
    child: Child,
    lines: std::io::Lines<BufReader<ChildStdout>>,
}

impl Candump {
    /// Starts `candump -L <interface>` with extra arguments (e.g. a receive buffer size).
    pub fn start(interface: &str, extra: &[&str]) -> Result<Self, ToolError> {
        let mut child = Command::new("candump")
            .args(extra)
            .arg("-L")
            .arg(interface)
            .stdout(Stdio::piped())
            .spawn()
            .map_err(|source| ToolError::Spawn {
                tool: "candump",
                source,
            })?;
        let stdout = child
            .stdout
            .take()
            .ok_or(ToolError::EndedEarly { tool: "candump" })?;
        Ok(Self {
            child,
            lines: BufReader::new(stdout).lines(),
        })
    }

    /// The next frame, as `ID#DATA` (the log format without timestamp and interface).
    pub fn next_frame(&mut self) -> Result<String, ToolError> {
        let line = self
            .lines
            .next()
            .ok_or(ToolError::EndedEarly { tool: "candump" })?
            .map_err(|source| ToolError::Read {
                tool: "candump",
                source,
            })?;
        Ok(line.rsplit(' ').next().unwrap_or_default().to_owned())
    }
}

impl Drop for Candump {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Runs a can-utils tool to completion.
pub fn run_tool(tool: &'static str, args: &[&str]) -> Result<(), ToolError> {
    let status = Command::new(tool)
        .args(args)
        .status()
        .map_err(|source| ToolError::Spawn { tool, source })?;
    if status.success() {
        Ok(())
    } else {
        Err(ToolError::Failed { tool, status })
    }
}

/// Image geometry of the frames exchanged over iceoryx2.
pub const FRAME_WIDTH: u32 = 640;
pub const FRAME_HEIGHT: u32 = 480;
pub const FRAME_BYTES: usize = (FRAME_WIDTH * FRAME_HEIGHT) as usize;

/// The user header in front of each `[u8]` luma payload: what a subscriber needs to
/// interpret the pixels without a copy.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("VservoLumaFrameHeader")]
pub struct FrameHeader {
    pub sequence: u64,
    pub width: u32,
    pub height: u32,
    pub stride: u32,
}

/// The deterministic test image of frame `sequence`, so the receiver can check every byte.
pub fn test_pixel(sequence: u64, index: usize) -> u8 {
    (index as u64)
        .wrapping_mul(31)
        .wrapping_add(sequence.wrapping_mul(7))
        .wrapping_add((index / FRAME_WIDTH as usize) as u64) as u8
}

/// The line of /proc/self/maps whose range holds `address`.
pub fn mapping_of(address: usize) -> Option<String> {
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    maps.lines()
        .find(|line| {
            let range = line.split_whitespace().next().unwrap_or("");
            let Some((start, end)) = range.split_once('-') else {
                return false;
            };
            match (
                usize::from_str_radix(start, 16),
                usize::from_str_radix(end, 16),
            ) {
                (Ok(start), Ok(end)) => (start..end).contains(&address),
                _ => false,
            }
        })
        .map(str::to_owned)
}

/// Whether `address` lies in a shared mapping of a file on /dev/shm: proof that a sample is
/// read in place from shared memory, not from a private copy.
pub fn is_in_shared_memory(address: usize) -> bool {
    mapping_of(address).is_some_and(|line| {
        let mut fields = line.split_whitespace();
        let perms = fields.nth(1).unwrap_or("");
        let path = fields.nth(3).unwrap_or("");
        perms.ends_with('s') && path.starts_with("/dev/shm/")
    })
}

/// Frames a subscriber may hold in its queue; with back-pressure the publisher waits when it
/// is full, so no frame is ever overwritten.
pub const FRAME_QUEUE: usize = 4;

/// The publish-subscribe service carrying luma frames: `[u8]` payloads of [`FRAME_BYTES`]
/// behind a [`FrameHeader`], lossless (no safe overflow).
pub fn frame_service(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<PortFactory<ipc::Service, [u8], FrameHeader>, Box<dyn std::error::Error>> {
    Ok(node
        .service_builder(&name.try_into()?)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .enable_safe_overflow(false)
        .subscriber_max_buffer_size(FRAME_QUEUE)
        .max_publishers(1)
        .max_subscribers(1)
        .open_or_create()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn test_image_changes_with_sequence_and_position() {
        assert_ne!(test_pixel(0, 0), test_pixel(1, 0));
        assert_ne!(test_pixel(0, 0), test_pixel(0, 1));
    }

    #[test]
    fn heap_memory_is_not_shared_memory() {
        let boxed = Box::new([0u8; 64]);
        assert!(!is_in_shared_memory(boxed.as_ptr() as usize));
    }
}
