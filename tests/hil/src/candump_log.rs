//! A `candump -L` of a whole run written to a file, bracketed by marker frames, and read
//! back as frames in bus order: what the CANopen log checks of the joint tests parse.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use vservo_can::{CanFrame, CanId, CanTransport, SocketCanTransport};

use crate::ToolError;

/// Marker frames that open and close the part of the log a test reads: standard ids no
/// node of the tests' buses uses (heartbeat ids of nodes 110 and 111), one data byte 0x5A.
pub const START_MARKER: u16 = 0x7ee;
pub const END_MARKER: u16 = 0x7ef;

/// One line of `candump -L`: "(seconds.micros) iface ID#DATA".
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedFrame {
    /// The kernel's receive time stamp (s).
    pub time_s: f64,
    pub id: u32,
    pub data: Vec<u8>,
}

impl LoggedFrame {
    /// As a frame of the CAN driver (to classify it with the CANopen decoders).
    pub fn frame(&self) -> Option<CanFrame> {
        CanFrame::data(CanId::standard(self.id as u16).ok()?, &self.data).ok()
    }
}

/// A standard-id data frame of a `candump -L` line; `None` for other lines and for
/// extended or remote frames (no CANopen object of these buses is one).
pub fn parse_line(line: &str) -> Option<LoggedFrame> {
    let mut fields = line.split_whitespace();
    let time_s = fields
        .next()?
        .trim_matches(|c| c == '(' || c == ')')
        .parse()
        .ok()?;
    let _interface = fields.next()?;
    let (id, data) = fields.next()?.split_once('#')?;
    if id.len() != 3 || data.starts_with('R') {
        return None;
    }
    let data = (0..data.len() / 2)
        .map(|i| u8::from_str_radix(&data[2 * i..2 * i + 2], 16))
        .collect::<Result<Vec<_>, _>>()
        .ok()?;
    Some(LoggedFrame {
        time_s,
        id: u32::from_str_radix(id, 16).ok()?,
        data,
    })
}

/// `candump -L <interface>` writing to a file, and a socket of its own to send markers.
pub struct CandumpLog {
    child: Child,
    path: PathBuf,
    marker_bus: SocketCanTransport,
}

/// How long a marker may take to show up in the log (candump is descheduled at times).
const MARK_PATIENCE: Duration = Duration::from_secs(20);

impl CandumpLog {
    /// Starts candump on `interface` (extra arguments first, e.g. `-r SIZE` for its receive
    /// buffer) writing to `path`, and returns once it logs the [`START_MARKER`].
    pub fn start(interface: &str, extra: &[&str], path: &Path) -> Result<Self, ToolError> {
        let file = File::create(path).map_err(|source| ToolError::Read {
            tool: "candump",
            source,
        })?;
        let child = Command::new("candump")
            .args(extra)
            .arg("-L")
            .arg(interface)
            .stdout(Stdio::from(file))
            .spawn()
            .map_err(|source| ToolError::Spawn {
                tool: "candump",
                source,
            })?;
        let marker_bus = SocketCanTransport::open(interface).map_err(ToolError::Bus)?;
        let mut log = Self {
            child,
            path: path.to_owned(),
            marker_bus,
        };
        log.mark(START_MARKER)?;
        Ok(log)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Sends `id` markers until the log shows one (so everything sent before it was seen).
    pub fn mark(&mut self, id: u16) -> Result<(), ToolError> {
        let text = format!("{id:03X}#5A");
        let marker = CanFrame::data(CanId::standard(id).map_err(ToolError::Bus)?, &[0x5a])
            .map_err(ToolError::Bus)?;
        let start = Instant::now();
        loop {
            self.marker_bus.send(&marker).map_err(ToolError::Bus)?;
            std::thread::sleep(Duration::from_millis(50));
            if std::fs::read_to_string(&self.path)
                .unwrap_or_default()
                .contains(&text)
            {
                return Ok(());
            }
            if start.elapsed() > MARK_PATIENCE {
                return Err(ToolError::MarkerNotLogged { id });
            }
        }
    }

    /// Marks the end, stops candump and returns the frames between the first start marker
    /// and the first end marker (the start markers left out, markers of the test's own
    /// kept), in bus order: vcan hands each frame to
    /// the per-CPU receive backlog of the sending CPU, so candump may print frames of
    /// different senders out of order; the kernel stamps them when they are queued, i.e. in
    /// bus order. One sender's frames keep their order (stable sort).
    pub fn finish(mut self) -> Result<Vec<LoggedFrame>, ToolError> {
        self.mark(END_MARKER)?;
        let _ = self.child.kill();
        let _ = self.child.wait();
        let text = std::fs::read_to_string(&self.path).map_err(|source| ToolError::Read {
            tool: "candump",
            source,
        })?;
        // With `-d` candump reports the frames its socket queue lost.
        let dropped: u64 = text.lines().filter_map(dropped_frames).sum();
        if dropped > 0 {
            return Err(ToolError::CandumpDropped { frames: dropped });
        }
        let frames: Vec<LoggedFrame> = text.lines().filter_map(parse_line).collect();
        let first = frames
            .iter()
            .position(|f| is_marker(f, START_MARKER))
            .ok_or(ToolError::MarkerNotLogged { id: START_MARKER })?;
        let last = frames
            .iter()
            .position(|f| is_marker(f, END_MARKER))
            .ok_or(ToolError::MarkerNotLogged { id: END_MARKER })?;
        let mut between: Vec<LoggedFrame> = frames[first..last]
            .iter()
            .filter(|f| f.id != u32::from(START_MARKER))
            .cloned()
            .collect();
        between.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
        Ok(between)
    }
}

impl Drop for CandumpLog {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The frames a `DROPCOUNT: dropped N CAN frame(s) on ...` line of `candump -d` reports.
pub fn dropped_frames(line: &str) -> Option<u64> {
    line.strip_prefix("DROPCOUNT: dropped ")?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// The index of the first marker frame `id` (one data byte 0x5A) in `frames`.
pub fn marker(frames: &[LoggedFrame], id: u16) -> Option<usize> {
    frames.iter().position(|f| is_marker(f, id))
}

/// Whether `frame` is a marker frame `id` as [`CandumpLog::mark`] sends it.
pub fn is_marker(frame: &LoggedFrame, id: u16) -> bool {
    frame.id == u32::from(id) && frame.data == [0x5a]
}

/// Indices of the SYNC frames (0x080, no data).
pub fn syncs(frames: &[LoggedFrame]) -> Vec<usize> {
    (0..frames.len())
        .filter(|&i| frames[i].id == 0x080 && frames[i].data.is_empty())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_candump_line_is_parsed_and_other_lines_are_not() {
        let frame = parse_line("(1700000000.123456) vcan0 203#0F00E8030000").unwrap();
        assert_eq!(frame.id, 0x203);
        assert_eq!(frame.data, [0x0f, 0x00, 0xe8, 0x03, 0x00, 0x00]);
        assert!((frame.time_s - 1_700_000_000.123456).abs() < 1e-6);
        assert!(parse_line("(1.0) vcan0 12345678#00").is_none());
        assert!(parse_line("(1.0) vcan0 123#R").is_none());
        assert!(parse_line("garbage").is_none());
    }

    #[test]
    fn a_drop_count_line_of_candump_is_read() {
        let line = "DROPCOUNT: dropped 3 CAN frames on 'vcan0' socket (total drops 5)";
        assert_eq!(dropped_frames(line), Some(3));
        let one = "DROPCOUNT: dropped 1 CAN frame on 'vcan0' socket (total drops 1)";
        assert_eq!(dropped_frames(one), Some(1));
        assert_eq!(dropped_frames("(1.0) vcan0 080#"), None);
    }
}
