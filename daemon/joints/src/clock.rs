//! Time for the cycle: a clock that reads and sleeps to absolute deadlines. The real one is
//! CLOCK_MONOTONIC with `clock_nanosleep(TIMER_ABSTIME)`, so a late wake-up never shifts the
//! following deadlines; the manual one lets tests run by cycles instead of wall time.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// Nanoseconds on one monotonic time base (the capture times of camera frames use the same).
pub trait Clock: Send + Sync {
    fn now_ns(&self) -> u64;
    /// Returns once `now_ns() >= deadline_ns`.
    fn sleep_until_ns(&self, deadline_ns: u64);
}

/// CLOCK_MONOTONIC.
#[derive(Clone, Copy, Debug, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: a valid timespec out-pointer; CLOCK_MONOTONIC always exists on Linux.
        unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
        ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
    }

    fn sleep_until_ns(&self, deadline_ns: u64) {
        let ts = libc::timespec {
            tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
        };
        // Interrupted sleeps (EINTR) are resumed against the same absolute deadline.
        loop {
            // SAFETY: valid timespec; a null remainder is allowed with TIMER_ABSTIME.
            let result = unsafe {
                libc::clock_nanosleep(
                    libc::CLOCK_MONOTONIC,
                    libc::TIMER_ABSTIME,
                    &ts,
                    std::ptr::null_mut(),
                )
            };
            if result != libc::EINTR {
                return;
            }
        }
    }
}

/// A clock that only moves when told to (or when someone sleeps on it): shared by clones.
#[derive(Clone, Debug, Default)]
pub struct ManualClock {
    now_ns: Arc<AtomicU64>,
}

impl ManualClock {
    pub fn new(start_ns: u64) -> Self {
        Self {
            now_ns: Arc::new(AtomicU64::new(start_ns)),
        }
    }

    pub fn advance_ns(&self, delta_ns: u64) {
        self.now_ns.fetch_add(delta_ns, Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn now_ns(&self) -> u64 {
        self.now_ns.load(Ordering::SeqCst)
    }

    /// Jumps to the deadline instead of waiting.
    fn sleep_until_ns(&self, deadline_ns: u64) {
        self.now_ns.fetch_max(deadline_ns, Ordering::SeqCst);
    }
}

/// Absolute deadlines every `period_ns`; a late cycle skips the deadlines it missed (and
/// counts them) rather than running a burst of catch-up cycles.
#[derive(Clone, Copy, Debug)]
pub struct CycleTimer {
    period_ns: u64,
    next_ns: u64,
    overruns: u64,
}

impl CycleTimer {
    /// The first deadline is one period after `start_ns`.
    pub fn new(period_ns: u64, start_ns: u64) -> Self {
        Self {
            period_ns: period_ns.max(1),
            next_ns: start_ns + period_ns.max(1),
            overruns: 0,
        }
    }

    /// Sleeps to the next deadline and returns it (the cycle's nominal time).
    pub fn wait(&mut self, clock: &dyn Clock) -> u64 {
        let now = clock.now_ns();
        if now > self.next_ns + self.period_ns {
            let missed = (now - self.next_ns) / self.period_ns;
            self.overruns += missed;
            self.next_ns += missed * self.period_ns;
        }
        clock.sleep_until_ns(self.next_ns);
        let deadline = self.next_ns;
        self.next_ns += self.period_ns;
        deadline
    }

    /// The deadline the next [`wait`](Self::wait) sleeps to.
    pub fn next_deadline_ns(&self) -> u64 {
        self.next_ns
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Deadlines skipped because a cycle ran late.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manual_clock_runs_by_deadlines() {
        let clock = ManualClock::new(1_000);
        let mut timer = CycleTimer::new(10, clock.now_ns());
        assert_eq!(timer.wait(&clock), 1_010);
        assert_eq!(timer.wait(&clock), 1_020);
        clock.advance_ns(35);
        assert_eq!(timer.wait(&clock), 1_050, "missed deadlines are skipped");
        assert_eq!(timer.overruns(), 2);
        assert_eq!(clock.now_ns(), 1_055);
    }

    #[test]
    fn monotonic_clock_sleeps_to_absolute_deadlines() {
        let clock = MonotonicClock;
        let start = clock.now_ns();
        clock.sleep_until_ns(start + 2_000_000);
        assert!(clock.now_ns() >= start + 2_000_000);
    }
}
