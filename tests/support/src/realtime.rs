//! The cell PC's SCHED_FIFO priorities, for suites that run the cell as it is deployed: a
//! busy CPU then tests vservo, not the fairness of the kernel's normal scheduler towards
//! the load.

/// `[realtime] priority` per process of `config/vservo.toml`, highest first: the simulated
/// cell above the joint driver (it stands for drives with processors of their own, which a
/// busy PC cannot make late), the bus cycle above the camera, the camera above the
/// consumers. The systemd units' `LimitRTPRIO=` allow exactly these (a test checks it).
pub const CELL_PC_PRIORITIES: [(&str, u32); 5] = [
    ("sim-cell", 85),
    ("joints", 80),
    ("camera", 70),
    ("controller", 70),
    ("tracker", 60),
];

/// The priority of `process` in [`CELL_PC_PRIORITIES`].
pub fn cell_pc_priority(process: &str) -> Option<u32> {
    CELL_PC_PRIORITIES
        .iter()
        .find(|(name, _)| *name == process)
        .map(|(_, priority)| *priority)
}

/// Whether this process may make a thread SCHED_FIFO at `priority` (root, or an
/// `RLIMIT_RTPRIO` that allows it): tried on a scratch thread, which then ends.
pub fn sched_fifo_permitted(priority: u32) -> bool {
    std::thread::spawn(move || {
        let param = libc::sched_param {
            sched_priority: priority as libc::c_int,
        };
        // SAFETY: changes the policy of this scratch thread only; `param` outlives the call.
        unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) == 0 }
    })
    .join()
    .unwrap_or(false)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_systemd_units_allow_exactly_the_cell_pc_priorities() {
        let units = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../systemd");
        for (process, priority) in CELL_PC_PRIORITIES {
            let unit = if process == "camera" {
                vec!["vservo-camera.service", "vservo-sim-camera.service"]
            } else {
                vec![match process {
                    "sim-cell" => "vservo-sim-cell.service",
                    "joints" => "vservo-joints.service",
                    "controller" => "vservo-controller.service",
                    _ => "vservo-tracker.service",
                }]
            };
            for unit in unit {
                let text = std::fs::read_to_string(units.join(unit)).unwrap();
                assert!(
                    text.lines()
                        .any(|line| line.trim() == format!("LimitRTPRIO={priority}")),
                    "{unit}: LimitRTPRIO={priority} expected"
                );
            }
        }
    }

    #[test]
    fn the_probe_answers_without_changing_the_caller() {
        let _ = sched_fifo_permitted(1);
        // SAFETY: sched_getscheduler of the calling thread.
        assert_eq!(unsafe { libc::sched_getscheduler(0) }, libc::SCHED_OTHER);
    }
}
