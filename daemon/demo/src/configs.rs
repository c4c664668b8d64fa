//! What the demo changes in the shipped configuration, as `--set` overrides rather than
//! copies: the simulated cell's user-space CAN bus named after the namespace (so parallel
//! demos and tests never share a bus) and, for the moving target, the object's velocity.
//! The overrides of each run are written into its output folder, so what ran is on record.

use std::path::Path;

use vservo_launcher::LauncherConfig;
use vservo_runtime::config_file::Override;

use super::DemoError;

/// The user-space bus of a demo in `namespace` (the shipped files' name for "vservo").
pub fn user_bus(namespace: &str) -> String {
    format!("user:{namespace}-cell")
}

/// The overrides of one run of `config` (with `--sim`) in `namespace`, recorded in
/// `dir/overrides.txt`.
pub fn overrides(
    config: &LauncherConfig,
    dir: &Path,
    namespace: &str,
    object_velocity: Option<[f64; 3]>,
) -> Result<Vec<Override>, DemoError> {
    let cell_path = config
        .cell_for(true)
        .ok_or_else(|| DemoError::NoSimulatedCell {
            config: config.path.clone(),
        })?;
    let cell = vservo_config::Cell::load(cell_path, &[])?;
    if cell.sim.is_none() {
        return Err(DemoError::NoSimulatedCell {
            config: config.path.clone(),
        });
    }
    let mut set = Vec::new();
    if cell.interface.starts_with("user:") {
        set.push(Override::new("cell.bus.interface", user_bus(namespace)));
    }
    if let Some(v) = object_velocity {
        let values: Vec<toml::Value> = v.iter().map(|&x| x.into()).collect();
        set.push(Override::new("cell.sim.object.velocity", values));
    }
    std::fs::create_dir_all(dir).map_err(|source| DemoError::Io {
        path: dir.to_owned(),
        source,
    })?;
    let record: String = set
        .iter()
        .map(|item| format!("--set {}\n", item.text))
        .collect();
    let path = dir.join("overrides.txt");
    std::fs::write(&path, record).map_err(|source| DemoError::Io { path, source })?;
    Ok(set)
}

#[cfg(test)]
mod tests {
    use super::*;
    use vservo_test_support::ScratchDir;

    #[test]
    fn a_run_sets_the_namespace_bus_and_the_velocity_on_the_shipped_cell() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/vservo.toml");
        let config = LauncherConfig::load(&root).expect("shipped vservo.toml");
        let dir = ScratchDir::new("demo", "configs");
        let set = overrides(&config, &dir, "demo-ns", Some([1.5, 0.0, 0.0])).expect("overrides");
        let record = std::fs::read_to_string(dir.join("overrides.txt")).expect("record");
        assert!(record.contains("cell.bus.interface"), "{record}");
        // The cell as the processes will read it.
        let cell_set: Vec<Override> = set.iter().filter_map(|o| o.strip_prefix("cell")).collect();
        let cell = vservo_config::Cell::load(config.cell_for(true).unwrap(), &cell_set)
            .expect("the overridden cell");
        assert_eq!(cell.interface, "user:demo-ns-cell");
        assert_eq!(cell.sim.unwrap().object.velocity, [1.5, 0.0, 0.0]);
    }
}
