//! Talking to the service manager (systemd, `Type=notify`): `READY=1` once a process's
//! services are open and its hardware is up, `STATUS=` lines an operator reads in
//! `systemctl status`, and `WATCHDOG=1` pings from a non-real-time thread **only while the
//! real-time loop is alive** — the loop bumps a [`Heartbeat`] (one relaxed atomic add, no
//! allocation, no system call) and the pinger stops pinging when the count stops moving, so
//! systemd kills and restarts a stalled process. Outside systemd (no `NOTIFY_SOCKET`) every
//! call is a no-op.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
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
    /// systemd's `WatchdogSec=` (pings go out at half of it).
    pub interval: Duration,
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
                    // Before the loop's first beat (start-up: opening services, bringing up
                    // hardware) the watchdog is fed regardless; TimeoutStartSec= bounds that.
                    while !stop.load(Ordering::Relaxed) {
                        std::thread::park_timeout(period);
                        if stop.load(Ordering::Relaxed) {
                            break;
                        }
                        let now = heartbeat.count();
                        if now == 0 {
                            ping();
                        } else if now != last {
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
        Self {
            interval,
            stop,
            thread,
        }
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

/// The environment variable of the fault-injection test hook (docs/cell-pc.md): read once
/// at start-up by [`Supervisor::start`]. The hook is compiled in only with the cargo feature
/// `fault-injection`, which only tests enable (their dev-dependencies); a binary built
/// without it — every production binary — refuses to start when the variable is set.
pub const FAULT_INJECTION_ENV: &str = "VSERVO_FAULT_INJECTION";
/// Its one fault: after SIGUSR2 the loop blocks forever at its next [`Supervisor::beat`]
/// while the watchdog thread lives on, so that only the service manager's watchdog (not a
/// crash) ends the process.
pub const STALL_LOOP_ON_SIGUSR2: &str = "stall-loop-on-sigusr2";

/// Whether this build has the fault-injection hook (the `fault-injection` feature).
pub const FAULT_INJECTION_BUILT: bool = cfg!(feature = "fault-injection");

/// How often the status line is refreshed under systemd.
const STATUS_PERIOD: Duration = Duration::from_secs(2);

/// Errors setting up supervision.
#[derive(Debug, thiserror::Error)]
pub enum SupervisionError {
    #[error("${FAULT_INJECTION_ENV}={0:?}: unknown (the only one is {STALL_LOOP_ON_SIGUSR2:?})")]
    UnknownFault(String),
    #[error(
        "${FAULT_INJECTION_ENV}={0:?} is set, but this binary has no fault-injection hook (a test-only cargo feature, `vservo-runtime/fault-injection`); unset it"
    )]
    FaultInjectionNotBuilt(String),
    #[error("installing the SIGUSR2 fault-injection handler failed")]
    Signal(#[source] std::io::Error),
    #[error(
        "{setting} = {wait:?} is not shorter than half the systemd watchdog ({half:?}): a loop waiting that long would be killed as stalled; shorten it or raise WatchdogSec="
    )]
    WaitBeyondWatchdog {
        setting: &'static str,
        wait: Duration,
        half: Duration,
    },
}

/// Builds the status line from the loop's rate (Hz, over the last refresh period); runs on
/// the status thread, so it may allocate.
pub type StatusLine = Box<dyn Fn(f64) -> String + Send>;

/// One process's side of the service manager: readiness, the heartbeat-gated watchdog, the
/// periodic status line, stopping, and the fault-injection hook. Dropping it sends
/// `STOPPING=1` and ends its threads.
pub struct Supervisor {
    heartbeat: Heartbeat,
    watchdog: Option<Watchdog>,
    status_line: Arc<Mutex<Option<StatusLine>>>,
    _status: Option<StatusThread>,
    #[cfg(feature = "fault-injection")]
    stall: Option<Arc<AtomicBool>>,
    stopping: AtomicBool,
}

impl Supervisor {
    /// Starts the watchdog thread when systemd asked for one (`WATCHDOG_USEC`) and, in a
    /// build with the `fault-injection` feature, installs the hook when
    /// [`FAULT_INJECTION_ENV`] asks for it (without the feature the variable is an error).
    pub fn start() -> Result<Self, SupervisionError> {
        #[cfg(feature = "fault-injection")]
        let stall = fault_hook()?;
        #[cfg(not(feature = "fault-injection"))]
        if let Ok(fault) = std::env::var(FAULT_INJECTION_ENV)
            && !fault.is_empty()
        {
            return Err(SupervisionError::FaultInjectionNotBuilt(fault));
        }
        // Both threads start here, before the process applies its real-time options to the
        // calling thread, so they stay in the normal scheduling class.
        let heartbeat = Heartbeat::new();
        let watchdog = Watchdog::start(&heartbeat);
        if let Some(watchdog) = &watchdog {
            tracing::info!(interval = ?watchdog.interval, "systemd watchdog enabled");
        }
        let status_line = Arc::new(Mutex::new(None));
        let status = std::env::var_os("NOTIFY_SOCKET")
            .map(|_| StatusThread::start(&heartbeat, status_line.clone()));
        Ok(Self {
            heartbeat,
            watchdog,
            status_line,
            _status: status,
            #[cfg(feature = "fault-injection")]
            stall,
            stopping: AtomicBool::new(false),
        })
    }

    /// `READY=1` with a first status line; from now on the loop must beat. Under systemd,
    /// `line` is then refreshed every two seconds by the status thread.
    pub fn ready(&mut self, first: &str, line: StatusLine) {
        self.heartbeat.beat();
        notify_ready(first);
        tracing::info!(status = first, "ready");
        if let Ok(mut slot) = self.status_line.lock() {
            *slot = Some(line);
        }
    }

    /// One loop iteration done: a relaxed atomic add (and, in a build with the test hook, a
    /// relaxed load) — no allocation, no system call.
    #[inline]
    pub fn beat(&self) {
        #[cfg(feature = "fault-injection")]
        if let Some(stall) = &self.stall
            && stall.load(Ordering::Relaxed)
        {
            stall_forever();
        }
        self.heartbeat.beat();
    }

    /// `STOPPING=1` (once), e.g. when SIGTERM starts a controlled stop.
    pub fn stopping(&self) {
        if !self.stopping.swap(true, Ordering::Relaxed) {
            notify_stopping();
        }
    }

    pub fn heartbeat(&self) -> &Heartbeat {
        &self.heartbeat
    }

    /// Refuses a configured wait (`setting`, e.g. a stall time-out) during which the loop
    /// does not beat and that would outlast the watchdog's ping period: the process would be
    /// killed as stalled while it merely waits.
    pub fn check_wait(
        &self,
        setting: &'static str,
        wait: Duration,
    ) -> Result<(), SupervisionError> {
        match &self.watchdog {
            Some(watchdog) if wait >= watchdog.interval / 2 => {
                Err(SupervisionError::WaitBeyondWatchdog {
                    setting,
                    wait,
                    half: watchdog.interval / 2,
                })
            }
            _ => Ok(()),
        }
    }

    /// Whether the service manager's watchdog is being fed.
    pub fn watchdog_enabled(&self) -> bool {
        self.watchdog.is_some()
    }
}

impl std::fmt::Debug for Supervisor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Supervisor")
            .field("beats", &self.heartbeat.count())
            .field("watchdog", &self.watchdog)
            .field("fault_injection", &self.fault_hook_armed())
            .finish_non_exhaustive()
    }
}

impl Supervisor {
    /// Whether the fault-injection hook is armed (never without the feature).
    fn fault_hook_armed(&self) -> bool {
        #[cfg(feature = "fault-injection")]
        return self.stall.is_some();
        #[cfg(not(feature = "fault-injection"))]
        false
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        self.stopping();
    }
}

/// The hook [`FAULT_INJECTION_ENV`] asks for: the SIGUSR2 flag, or none.
#[cfg(feature = "fault-injection")]
fn fault_hook() -> Result<Option<Arc<AtomicBool>>, SupervisionError> {
    match std::env::var(FAULT_INJECTION_ENV) {
        Ok(fault) if fault == STALL_LOOP_ON_SIGUSR2 => {
            let flag = Arc::new(AtomicBool::new(false));
            signal_hook::flag::register(signal_hook::consts::SIGUSR2, flag.clone())
                .map_err(SupervisionError::Signal)?;
            tracing::warn!(
                "test hook {FAULT_INJECTION_ENV}={STALL_LOOP_ON_SIGUSR2}: SIGUSR2 stalls the loop"
            );
            Ok(Some(flag))
        }
        Ok(fault) if !fault.is_empty() => Err(SupervisionError::UnknownFault(fault)),
        _ => Ok(None),
    }
}

#[cfg(feature = "fault-injection")]
#[cold]
fn stall_forever() -> ! {
    tracing::error!("test hook: SIGUSR2 received, the loop stalls now (watchdog thread alive)");
    loop {
        std::thread::park();
    }
}

/// Refreshes `STATUS=` every [`STATUS_PERIOD`] with the loop rate.
struct StatusThread {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for StatusThread {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("StatusThread")
    }
}

impl StatusThread {
    fn start(heartbeat: &Heartbeat, line: Arc<Mutex<Option<StatusLine>>>) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let heartbeat = heartbeat.clone();
        let thread = {
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("status".into())
                .spawn(move || {
                    let mut last = heartbeat.count();
                    let mut since = std::time::Instant::now();
                    while !stop.load(Ordering::Relaxed) {
                        std::thread::park_timeout(STATUS_PERIOD);
                        if stop.load(Ordering::Relaxed) {
                            break;
                        }
                        let now = heartbeat.count();
                        let rate = (now - last) as f64 / since.elapsed().as_secs_f64().max(1e-3);
                        last = now;
                        since = std::time::Instant::now();
                        let text = match line.lock() {
                            Ok(line) => line.as_ref().map(|line| line(rate)),
                            Err(_) => None,
                        };
                        if let Some(text) = text {
                            notify_status(&text);
                        }
                    }
                })
                .ok()
        };
        Self { stop, thread }
    }
}

impl Drop for StatusThread {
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

    /// Held by every test that starts a supervisor or sets [`FAULT_INJECTION_ENV`]: the
    /// variable is process-wide and read by `Supervisor::start`.
    static ENVIRONMENT: Mutex<()> = Mutex::new(());

    fn environment() -> std::sync::MutexGuard<'static, ()> {
        ENVIRONMENT
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    #[test]
    fn a_wait_beyond_half_the_watchdog_is_refused() {
        let _environment = environment();
        let mut supervisor = Supervisor::start().expect("no fault injection asked for");
        assert!(
            supervisor
                .check_wait("any", Duration::from_secs(60))
                .is_ok(),
            "no watchdog"
        );
        supervisor.watchdog = Some(Watchdog::with_interval(
            supervisor.heartbeat(),
            Duration::from_secs(5),
            Box::new(|| {}),
        ));
        assert!(
            supervisor
                .check_wait("x.toml key", Duration::from_millis(2000))
                .is_ok()
        );
        let refused = supervisor
            .check_wait("x.toml key", Duration::from_millis(3000))
            .expect_err("3 s against a 2.5 s ping period");
        assert!(
            refused
                .to_string()
                .starts_with("x.toml key = 3s is not shorter"),
            "{refused}"
        );
    }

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

    #[cfg(not(feature = "fault-injection"))]
    #[test]
    fn without_the_feature_the_fault_variable_is_refused() {
        let _environment = environment();
        // SAFETY (env): the other tests that read or write it wait for `ENVIRONMENT`.
        unsafe { std::env::set_var(FAULT_INJECTION_ENV, STALL_LOOP_ON_SIGUSR2) };
        let result = Supervisor::start();
        unsafe { std::env::remove_var(FAULT_INJECTION_ENV) };
        let error = result.expect_err("refused").to_string();
        assert!(
            error.contains(FAULT_INJECTION_ENV) && error.contains("fault-injection"),
            "{error}"
        );
    }

    #[cfg(feature = "fault-injection")]
    #[test]
    fn the_fault_hook_stalls_the_loop_on_sigusr2_and_the_watchdog_stops_pinging() {
        let _environment = environment();
        // SAFETY (env): the other tests that read or write it wait for `ENVIRONMENT`.
        unsafe { std::env::set_var(FAULT_INJECTION_ENV, "stall-everything") };
        assert!(matches!(
            Supervisor::start(),
            Err(SupervisionError::UnknownFault(fault)) if fault == "stall-everything"
        ));
        unsafe { std::env::set_var(FAULT_INJECTION_ENV, STALL_LOOP_ON_SIGUSR2) };
        let supervisor = Arc::new(Supervisor::start().unwrap());
        unsafe { std::env::remove_var(FAULT_INJECTION_ENV) };
        let pings = Arc::new(AtomicU64::new(0));
        let counter = pings.clone();
        let _watchdog = Watchdog::with_interval(
            supervisor.heartbeat(),
            Duration::from_millis(40),
            Box::new(move || {
                counter.fetch_add(1, Ordering::Relaxed);
            }),
        );
        let looping = supervisor.clone();
        std::thread::spawn(move || {
            loop {
                looping.beat();
                std::thread::sleep(Duration::from_millis(2));
            }
        });
        std::thread::sleep(Duration::from_millis(100));
        assert!(supervisor.heartbeat().count() > 10);
        assert!(pings.load(Ordering::Relaxed) > 0);
        // SAFETY: raise(3) with a signal that has a handler installed.
        unsafe { libc::raise(libc::SIGUSR2) };
        std::thread::sleep(Duration::from_millis(60));
        let stalled_at = supervisor.heartbeat().count();
        let pings_at = pings.load(Ordering::Relaxed);
        std::thread::sleep(Duration::from_millis(200));
        assert_eq!(
            supervisor.heartbeat().count(),
            stalled_at,
            "the loop went on"
        );
        assert!(
            pings.load(Ordering::Relaxed) <= pings_at + 1,
            "pinged while stalled"
        );
    }
}
