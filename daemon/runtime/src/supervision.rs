//! Talking to the service manager (systemd, `Type=notify`): `READY=1` once a process's
//! services are open and its hardware is up, `STATUS=` lines an operator reads in
//! `systemctl status`, and `WATCHDOG=1` pings from a non-real-time thread **only while the
//! real-time loop is alive** — the loop bumps a [`Heartbeat`] (one relaxed atomic add, no
//! allocation, no system call) and the pinger stops pinging when the count stops moving, so
//! systemd kills and restarts a stalled process. Outside systemd (no `NOTIFY_SOCKET`) every
//! call is a no-op.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use sd_notify::NotifyState;

/// Tells the service manager that start-up is complete, with a status line.
pub fn notify_ready(status: &str) {
    send(&[NotifyState::Ready, NotifyState::Status(status)]);
}

/// Replaces the status line shown by `systemctl status`.
pub fn notify_status(status: &str) {
    send(&[NotifyState::Status(status)]);
}

/// Tells the service manager that the process is stopping.
pub fn notify_stopping() {
    send(&[NotifyState::Stopping]);
}

fn send(states: &[NotifyState<'_>]) {
    if std::env::var_os("NOTIFY_SOCKET").is_none() {
        return;
    }
    if let Err(error) = sd_notify::notify(false, states) {
        tracing::warn!(%error, "cannot notify the service manager");
    }
}

/// The loop's sign of life: cheap enough to call every cycle.
#[derive(Debug, Clone, Default)]
pub struct Heartbeat(Arc<AtomicU64>);

impl Heartbeat {
    pub fn new() -> Self {
        Self::default()
    }

    /// One loop iteration done.
    pub fn beat(&self) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }

    pub fn count(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }
}

/// Pings the watchdog at half its interval while the heartbeat moves; dropped → stops.
#[derive(Debug)]
pub struct Watchdog {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Watchdog {
    /// Starts pinging if the service manager asked for a watchdog (`WatchdogSec=`);
    /// `None` otherwise. The thread runs at normal priority, never in the real-time class.
    pub fn start(heartbeat: &Heartbeat) -> Option<Self> {
        let mut usec = 0;
        if !sd_notify::watchdog_enabled(false, &mut usec) || usec == 0 {
            return None;
        }
        Some(Self::with_interval(
            heartbeat,
            Duration::from_micros(usec),
            Box::new(|| send(&[NotifyState::Watchdog])),
        ))
    }

    /// Pings through `ping` every `interval / 2` while `heartbeat` advances (tests pass
    /// their own `ping`).
    pub fn with_interval(
        heartbeat: &Heartbeat,
        interval: Duration,
        ping: Box<dyn Fn() + Send>,
    ) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let heartbeat = heartbeat.clone();
        let thread = {
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("watchdog".into())
                .spawn(move || {
                    let period = interval / 2;
                    let mut last = heartbeat.count();
                    let mut stalled = false;
                    while !stop.load(Ordering::Relaxed) {
                        std::thread::park_timeout(period);
                        if stop.load(Ordering::Relaxed) {
                            break;
                        }
                        let now = heartbeat.count();
                        if now != last {
                            ping();
                            if stalled {
                                tracing::info!("loop alive again: watchdog pings resumed");
                                stalled = false;
                            }
                        } else if !stalled {
                            tracing::error!(
                                "loop stalled: no iteration in {period:?}; watchdog pings stopped"
                            );
                            stalled = true;
                        }
                        last = now;
                    }
                })
                .ok()
        };
        Self { stop, thread }
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            thread.thread().unpark();
            let _ = thread.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pings_only_while_the_loop_beats() {
        let heartbeat = Heartbeat::new();
        let pings = Arc::new(AtomicU64::new(0));
        let counter = pings.clone();
        let watchdog = Watchdog::with_interval(
            &heartbeat,
            Duration::from_millis(40),
            Box::new(move || {
                counter.fetch_add(1, Ordering::Relaxed);
            }),
        );
        for _ in 0..20 {
            heartbeat.beat();
            std::thread::sleep(Duration::from_millis(10));
        }
        let while_alive = pings.load(Ordering::Relaxed);
        assert!(while_alive >= 3, "{while_alive} pings in 200 ms");
        // The loop stalls: after at most one more ping (the last beats), pings stop.
        std::thread::sleep(Duration::from_millis(60));
        let settled = pings.load(Ordering::Relaxed);
        std::thread::sleep(Duration::from_millis(200));
        assert_eq!(
            pings.load(Ordering::Relaxed),
            settled,
            "pinged while stalled"
        );
        drop(watchdog);
    }

    #[test]
    fn outside_systemd_nothing_happens() {
        // SAFETY-free: the test process has no NOTIFY_SOCKET unless run under systemd.
        if std::env::var_os("NOTIFY_SOCKET").is_none() {
            notify_ready("ready");
            notify_status("status");
            assert!(Watchdog::start(&Heartbeat::new()).is_none());
        }
    }
}
