//! What the bench changes in the shipped configuration, as `vservo up --set` overrides (no
//! copy): the simulated cell's user-space CAN bus gets a name of the bench's own (two cells
//! on one bus file would drive each other's arms) and, for the real-time configuration, each
//! listed process's `[realtime] priority` is set.

use vservo_config::{Cell, ConfigFileError, Override};
use vservo_launcher::LauncherConfig;

/// What to change.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Overrides {
    /// The user-space bus of the cell (without `user:`), if the cell is on one.
    pub bus: String,
    /// `[realtime] priority` per process name of vservo.toml; processes not listed keep theirs.
    pub priorities: Vec<(String, u32)>,
}

/// The `--set` overrides of `overrides` for `launcher` with `--sim`.
pub fn overrides(
    launcher: &LauncherConfig,
    overrides: &Overrides,
) -> Result<Vec<Override>, ConfigFileError> {
    let mut set = Vec::new();
    if let Some(cell) = launcher.cell_for(true)
        && Cell::load(cell, &[])?.interface.starts_with("user:")
    {
        set.push(Override::new(
            "cell.bus.interface",
            format!("user:{}", overrides.bus),
        ));
    }
    for (process, priority) in &overrides.priorities {
        set.push(Override::new(
            &format!("{process}.realtime.priority"),
            i64::from(*priority),
        ));
    }
    Ok(set)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn a_private_bus_and_the_requested_priorities_only() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/vservo.toml");
        let launcher = LauncherConfig::load(&path).unwrap();
        let set = overrides(
            &launcher,
            &Overrides {
                bus: "bench-1".into(),
                priorities: vec![("joints".into(), 80)],
            },
        )
        .unwrap();
        let texts: Vec<&str> = set.iter().map(|o| o.text.as_str()).collect();
        assert_eq!(
            texts,
            [
                "cell.bus.interface=\"user:bench-1\"",
                "joints.realtime.priority=80"
            ]
        );
    }
}
