//! Real-time options from config: SCHED_FIFO (thread-priority), CPU affinity
//! (sched_setaffinity) and mlockall. A refusal (no CAP_SYS_NICE, a CPU that does not exist,
//! RLIMIT_MEMLOCK) is not fatal: the process runs without it, and one warning lists all that
//! was refused.

use thread_priority::{
    RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
    set_thread_priority_and_policy, thread_native_id,
};

use serde::Deserialize;

/// Real-time options of a process (the `[realtime]` table of its configuration file); each
/// one that is refused is reported in one warning and skipped.
#[derive(Debug, Clone, Default, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority 1..=99 for the loop thread; 0 keeps normal scheduling.
    #[serde(default)]
    pub priority: u8,
    /// CPUs the process may run on; empty keeps the inherited affinity.
    #[serde(default)]
    pub cpus: Vec<usize>,
    /// Lock all current and future memory (mlockall), so no page fault stalls a cycle.
    #[serde(default)]
    pub lock_memory: bool,
}

impl RealtimeConfig {
    /// Checks the values; the error names the key below `[realtime]` and the problem.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        if self.priority > 99 {
            return Err((
                "realtime.priority",
                "SCHED_FIFO priorities are 1..=99 (0: off)".into(),
            ));
        }
        let cpu_limit = libc::CPU_SETSIZE as usize;
        if let Some(cpu) = self.cpus.iter().find(|&&cpu| cpu >= cpu_limit) {
            return Err(("realtime.cpus", format!("CPU {cpu} is beyond {cpu_limit}")));
        }
        Ok(())
    }
}

/// Whether this process may make a thread SCHED_FIFO at `priority` (root, or an
/// `RLIMIT_RTPRIO` that allows it): tried on a scratch thread, which then ends. For a
/// launcher that asks its children for real-time priorities only where they will get them.
pub fn sched_fifo_permitted(priority: u8) -> bool {
    std::thread::spawn(move || {
        let param = libc::sched_param {
            sched_priority: libc::c_int::from(priority),
        };
        // SAFETY: changes the policy of this scratch thread only; `param` outlives the call.
        unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) == 0 }
    })
    .join()
    .unwrap_or(false)
}

/// What was applied and what was refused, with the reason.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct RealtimeReport {
    pub applied: Vec<String>,
    pub refused: Vec<String>,
}

/// Applies `config` to the calling thread (priority) and process (affinity, memory lock).
pub fn apply_realtime(config: &RealtimeConfig) -> RealtimeReport {
    let mut report = RealtimeReport::default();
    if config.priority > 0 {
        let result = ThreadPriorityValue::try_from(config.priority)
            .map_err(|error| error.to_string())
            .and_then(|value| {
                set_thread_priority_and_policy(
                    thread_native_id(),
                    ThreadPriority::Crossplatform(value),
                    ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
                )
                .map_err(|error| format!("{error:?}"))
            });
        match result {
            Ok(()) => report
                .applied
                .push(format!("SCHED_FIFO priority {}", config.priority)),
            Err(reason) => report.refused.push(format!(
                "SCHED_FIFO priority {} ({reason}; needs CAP_SYS_NICE or an rtprio limit)",
                config.priority
            )),
        }
    }
    if !config.cpus.is_empty() {
        match set_affinity(&config.cpus) {
            Ok(()) => report
                .applied
                .push(format!("CPU affinity {:?}", config.cpus)),
            Err(error) => report
                .refused
                .push(format!("CPU affinity {:?} ({error})", config.cpus)),
        }
    }
    if config.lock_memory {
        // SAFETY: mlockall takes flags only.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            report.applied.push("mlockall".to_owned());
        } else {
            report.refused.push(format!(
                "mlockall ({}; needs CAP_IPC_LOCK or a larger RLIMIT_MEMLOCK)",
                std::io::Error::last_os_error()
            ));
        }
    }
    if !report.refused.is_empty() {
        tracing::warn!(
            refused = %report.refused.join("; "),
            "real-time options not permitted; running without them"
        );
    }
    if !report.applied.is_empty() {
        tracing::info!(applied = %report.applied.join(", "), "real-time options applied");
    }
    report
}

fn set_affinity(cpus: &[usize]) -> Result<(), std::io::Error> {
    // SAFETY: cpu_set_t is plain data; zeroed is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for &cpu in cpus {
        if cpu >= libc::CPU_SETSIZE as usize {
            return Err(std::io::Error::from_raw_os_error(libc::EINVAL));
        }
        // SAFETY: cpu is below CPU_SETSIZE, within the set.
        unsafe { libc::CPU_SET(cpu, &mut set) };
    }
    // SAFETY: a valid set of the size passed, for this process (pid 0).
    let rc = unsafe { libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &set) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn current_affinity() -> libc::cpu_set_t {
        // SAFETY: as in set_affinity.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        let rc = unsafe { libc::sched_getaffinity(0, size_of::<libc::cpu_set_t>(), &mut set) };
        assert_eq!(rc, 0);
        set
    }

    #[test]
    fn out_of_range_values_name_their_key() {
        let priority = RealtimeConfig {
            priority: 120,
            ..RealtimeConfig::default()
        };
        assert_eq!(priority.check().unwrap_err().0, "realtime.priority");
        let cpus = RealtimeConfig {
            cpus: vec![100_000],
            ..RealtimeConfig::default()
        };
        assert_eq!(cpus.check().unwrap_err().0, "realtime.cpus");
        assert!(RealtimeConfig::default().check().is_ok());
    }

    #[test]
    fn nothing_configured_does_nothing() {
        assert_eq!(
            apply_realtime(&RealtimeConfig::default()),
            RealtimeReport::default()
        );
    }

    #[test]
    fn a_cpu_that_does_not_exist_is_refused_not_fatal() {
        let before = current_affinity();
        let report = apply_realtime(&RealtimeConfig {
            cpus: vec![1000],
            ..RealtimeConfig::default()
        });
        assert!(report.applied.is_empty());
        assert_eq!(report.refused.len(), 1, "{report:?}");
        assert!(report.refused[0].contains("CPU affinity [1000]"));
        // Affinity unchanged.
        let after = current_affinity();
        // SAFETY: comparing plain data.
        let same = (0..libc::CPU_SETSIZE as usize)
            .all(|cpu| unsafe { libc::CPU_ISSET(cpu, &before) == libc::CPU_ISSET(cpu, &after) });
        assert!(same);
    }
}
