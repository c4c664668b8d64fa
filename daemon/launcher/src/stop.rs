//! The stop request shared by the caller, the signal handlers and the supervisor thread.
//! (Not `vservo_messages::Shutdown`: that one is tied to a WaitSet in one thread, the
//! launcher needs a flag it can hand to its supervisor thread and set from a demo.)

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use signal_hook::consts::{SIGINT, SIGTERM};

use crate::LaunchError;

/// Set once to stop the stack.
#[derive(Debug, Clone, Default)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// A flag only set by [`request`](Self::request).
    pub fn new() -> Self {
        Self::default()
    }

    /// A flag that SIGTERM and SIGINT set too (signal-hook; the handlers stay installed).
    /// A second SIGTERM/SIGINT while the flag is already set ends the process at once with
    /// exit code 1 (an operator's second Ctrl-C during a slow stop); the children then get
    /// their SIGTERM through `PR_SET_PDEATHSIG`.
    pub fn on_signals() -> Result<Self, LaunchError> {
        let flag = Self::new();
        for signal in [SIGTERM, SIGINT] {
            // Registered first, so it sees the flag as it was before this signal.
            signal_hook::flag::register_conditional_shutdown(signal, 1, Arc::clone(&flag.0))
                .map_err(LaunchError::Signals)?;
            signal_hook::flag::register(signal, Arc::clone(&flag.0))
                .map_err(LaunchError::Signals)?;
        }
        Ok(flag)
    }

    pub fn request(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    pub fn is_requested(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}
