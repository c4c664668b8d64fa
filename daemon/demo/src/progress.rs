//! One line per move: on a terminal it is rewritten in place while the move runs, otherwise
//! only the finished line is printed (logs and CI output stay readable).

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

/// How often the in-place line is redrawn.
const REDRAW: Duration = Duration::from_millis(100);

pub struct Progress {
    terminal: bool,
    last_draw: Option<Instant>,
}

impl Progress {
    pub fn new() -> Self {
        Self {
            terminal: std::io::stdout().is_terminal(),
            last_draw: None,
        }
    }

    fn line(
        label: &str,
        elapsed_s: f64,
        position_cm: f64,
        rotation_rad: f64,
        note: &str,
    ) -> String {
        format!(
            "{label:<28} {elapsed_s:6.1} s   error {position_cm:8.3} cm {rotation_rad:8.4} rad  {note}"
        )
    }

    /// The move is still running (drawn at most every [`REDRAW`], on a terminal only).
    pub fn update(&mut self, label: &str, elapsed_s: f64, position_cm: f64, rotation_rad: f64) {
        if !self.terminal || self.last_draw.is_some_and(|t| t.elapsed() < REDRAW) {
            return;
        }
        self.last_draw = Some(Instant::now());
        let mut out = std::io::stdout().lock();
        let line = Self::line(label, elapsed_s, position_cm, rotation_rad, "…");
        let _ = write!(out, "\r\x1b[2K{line}");
        let _ = out.flush();
    }

    /// The move's final line (replaces the in-place one).
    pub fn finish(
        &mut self,
        label: &str,
        elapsed_s: f64,
        position_cm: f64,
        rotation_rad: f64,
        note: &str,
    ) {
        self.last_draw = None;
        let line = Self::line(label, elapsed_s, position_cm, rotation_rad, note);
        let mut out = std::io::stdout().lock();
        if self.terminal {
            let _ = write!(out, "\r\x1b[2K");
        }
        let _ = writeln!(out, "{line}");
        let _ = out.flush();
    }

    /// A plain message between moves.
    pub fn say(&mut self, message: &str) {
        let mut out = std::io::stdout().lock();
        if self.terminal && self.last_draw.take().is_some() {
            let _ = write!(out, "\r\x1b[2K");
        }
        let _ = writeln!(out, "{message}");
        let _ = out.flush();
    }
}
