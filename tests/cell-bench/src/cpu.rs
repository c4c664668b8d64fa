//! CPU time of a process from `/proc/<pid>/stat` (utime + stime, all threads), so each
//! process's use over the run is the difference of two readings.

use std::path::PathBuf;
use std::time::Duration;

#[derive(Debug, thiserror::Error)]
pub enum CpuError {
    #[error("cannot read {path:?} (did the process exit?)")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path:?} does not have the layout of proc(5): {reason}")]
    Format { path: PathBuf, reason: &'static str },
}

/// CPU time a process has used so far, in clock ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CpuTicks {
    pub user: u64,
    pub system: u64,
}

impl CpuTicks {
    pub fn total(&self) -> u64 {
        self.user + self.system
    }
}

/// utime and stime (fields 14 and 15) of a `/proc/<pid>/stat` line. The command name (field
/// 2) is in parentheses and may itself contain spaces and parentheses, so fields are counted
/// from the last `)`.
pub fn parse_stat(line: &str) -> Result<CpuTicks, &'static str> {
    let after_name = line
        .rfind(')')
        .map(|end| &line[end + 1..])
        .ok_or("no `)` closing the command name")?;
    // Fields from 3 (state) on; utime is field 14, i.e. index 11 here.
    let mut fields = after_name.split_ascii_whitespace().skip(11);
    let mut next = || {
        fields
            .next()
            .ok_or("fewer than 15 fields")?
            .parse::<u64>()
            .map_err(|_| "utime or stime is not a number")
    };
    Ok(CpuTicks {
        user: next()?,
        system: next()?,
    })
}

/// The CPU time of `pid` (`None`: this process).
pub fn read_ticks(pid: Option<u32>) -> Result<CpuTicks, CpuError> {
    let path = match pid {
        Some(pid) => PathBuf::from(format!("/proc/{pid}/stat")),
        None => PathBuf::from("/proc/self/stat"),
    };
    let text = std::fs::read_to_string(&path).map_err(|source| CpuError::Read {
        path: path.clone(),
        source,
    })?;
    parse_stat(&text).map_err(|reason| CpuError::Format { path, reason })
}

/// Steal time (field 8 of the `cpu` line of `/proc/stat`, clock ticks summed over the CPUs):
/// time the hypervisor ran something else while this VM's vCPUs wanted to run, as the guest
/// accounts it (on this Firecracker VM the stalls that cost cycles do not show in it: the
/// bench's probes find those).
pub fn parse_steal(proc_stat: &str) -> Result<u64, &'static str> {
    let line = proc_stat
        .lines()
        .find(|line| line.starts_with("cpu "))
        .ok_or("no `cpu` line")?;
    line.split_ascii_whitespace()
        .nth(8)
        .ok_or("fewer than 8 values on the `cpu` line")?
        .parse()
        .map_err(|_| "steal is not a number")
}

/// The machine's steal time so far, clock ticks.
pub fn read_steal() -> Result<u64, CpuError> {
    let path = PathBuf::from("/proc/stat");
    let text = std::fs::read_to_string(&path).map_err(|source| CpuError::Read {
        path: path.clone(),
        source,
    })?;
    parse_steal(&text).map_err(|reason| CpuError::Format { path, reason })
}

/// How many threads of `pid` run under SCHED_FIFO (the real-time configuration's check that
/// `[realtime] priority` was applied and not refused).
pub fn fifo_threads(pid: u32) -> usize {
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return 0;
    };
    tasks
        .flatten()
        .filter_map(|task| task.file_name().to_str()?.parse::<libc::pid_t>().ok())
        // SAFETY: sched_getscheduler only reads the policy of a thread id (-1 if it is gone).
        .filter(|&tid| unsafe { libc::sched_getscheduler(tid) } == libc::SCHED_FIFO)
        .count()
}

/// Clock ticks per second (`sysconf(_SC_CLK_TCK)`, 100 on Linux).
pub fn ticks_per_second() -> u64 {
    // SAFETY: sysconf has no preconditions.
    let ticks = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    u64::try_from(ticks).ok().filter(|&t| t > 0).unwrap_or(100)
}

/// CPU use between two readings `elapsed` apart, as a percentage of one core.
pub fn percent_of_one_core(before: CpuTicks, after: CpuTicks, elapsed: Duration) -> f64 {
    let ticks = after.total().saturating_sub(before.total()) as f64;
    let seconds = elapsed.as_secs_f64();
    if seconds <= 0.0 {
        return 0.0;
    }
    100.0 * ticks / ticks_per_second() as f64 / seconds
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steal_is_the_eighth_value_of_the_cpu_line() {
        let stat =
            "cpu  731 2 254 546801 40 0 12 11645 0 0\ncpu0 300 1 100 270000 20 0 6 5800 0 0\n";
        assert_eq!(parse_steal(stat), Ok(11645));
        assert!(parse_steal("intr 1 2 3\n").is_err());
        assert!(parse_steal("cpu  1 2 3\n").is_err());
    }

    #[test]
    fn a_command_name_with_spaces_and_parentheses_does_not_shift_the_fields() {
        let line = "4242 (vservo (x) y) S 1 4242 4242 0 -1 4194560 120 0 0 0 731 254 0 0 20 0 3 0 \
                    1000 1000000 500 18446744073709551615";
        assert_eq!(
            parse_stat(line),
            Ok(CpuTicks {
                user: 731,
                system: 254
            })
        );
    }

    #[test]
    fn a_truncated_line_is_an_error() {
        assert!(parse_stat("1 (init) S 0 1").is_err());
        assert!(parse_stat("no parentheses").is_err());
    }

    #[test]
    fn this_process_can_be_read_and_its_use_is_a_percentage() {
        let before = read_ticks(None).unwrap();
        let start = std::time::Instant::now();
        let mut spin = 0u64;
        while start.elapsed() < Duration::from_millis(200) {
            spin = std::hint::black_box(spin.wrapping_add(1));
        }
        let after = read_ticks(None).unwrap();
        let percent = percent_of_one_core(before, after, start.elapsed());
        // Busy on one thread for 200 ms: most of one core, never more than two cores.
        assert!(percent > 20.0 && percent <= 200.0, "{percent}");
    }

    #[test]
    fn a_normally_scheduled_process_has_no_fifo_thread() {
        assert_eq!(fifo_threads(std::process::id()), 0);
    }
}
