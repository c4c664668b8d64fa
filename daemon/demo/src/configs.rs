//! The demo's copies of the cell and joint-driver files: the user-space CAN bus named after
//! the namespace (so parallel demos and tests never share a bus) and, for the moving target,
//! the cell's `[object] velocity`. The copies live in the run's output folder, so what ran
//! is on record; relative file references inside them are made absolute.

use std::path::{Path, PathBuf};

use vservo_launcher::{BinarySpec, LauncherConfig, ProcessSpec};

use super::DemoError;

const CELL_BINARY: &str = "vservo-sim-cell";
const JOINTS_BINARY: &str = "vservo-joints";

fn is_binary(spec: &ProcessSpec, name: &str) -> bool {
    match &spec.binary {
        BinarySpec::Name(n) => n == name,
        BinarySpec::Path(p) => p.file_name().is_some_and(|f| f == name),
    }
}

/// The user-space bus of a demo in `namespace` (the shipped files' name for "vservo").
pub fn user_bus(namespace: &str) -> String {
    format!("user:{namespace}-cell")
}

/// Points the cell and the joint driver of `config` (with `--sim`) at copies in `dir`.
pub fn prepare(
    config: &mut LauncherConfig,
    dir: &Path,
    namespace: &str,
    object_velocity: Option<[f64; 3]>,
) -> Result<(), DemoError> {
    std::fs::create_dir_all(dir).map_err(|source| DemoError::Io {
        path: dir.to_owned(),
        source,
    })?;
    let bus = user_bus(namespace);
    let cell = config
        .processes
        .iter_mut()
        .find(|p| is_binary(p, CELL_BINARY))
        .ok_or(DemoError::NoSimulatedCell {
            config: config.path.clone(),
        })?;
    let source = cell.config_for(true).to_owned();
    let copy = dir.join("sim-cell.toml");
    write_copy(&source, &copy, |table| {
        if let Some(cell) = table.get_mut("cell").and_then(toml::Value::as_table_mut)
            && cell
                .get("interface")
                .and_then(toml::Value::as_str)
                .is_some_and(|i| i.starts_with("user:"))
        {
            cell.insert("interface".into(), bus.clone().into());
        }
        if let Some(v) = object_velocity {
            let object = table
                .entry("object")
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            if let Some(object) = object.as_table_mut() {
                let values: Vec<toml::Value> = v.iter().map(|&x| x.into()).collect();
                object.insert("velocity".into(), values.into());
            }
        }
    })?;
    cell.config = copy;
    cell.sim_config = None;

    if let Some(joints) = config
        .processes
        .iter_mut()
        .find(|p| is_binary(p, JOINTS_BINARY))
    {
        let source = joints.config_for(true).to_owned();
        let copy = dir.join("joints-sim.toml");
        write_copy(&source, &copy, |table| {
            if let Some(bus_table) = table.get_mut("bus").and_then(toml::Value::as_table_mut)
                && bus_table
                    .get("interface")
                    .and_then(toml::Value::as_str)
                    .is_some_and(|i| i.starts_with("user:"))
            {
                bus_table.insert("interface".into(), bus.clone().into());
            }
        })?;
        joints.sim_config = Some(copy);
    }
    Ok(())
}

/// Copies the TOML file `source` to `target` after `edit`, with every relative string that
/// names an existing `.toml` file next to `source` made absolute.
fn write_copy(
    source: &Path,
    target: &Path,
    edit: impl FnOnce(&mut toml::Table),
) -> Result<(), DemoError> {
    let text = std::fs::read_to_string(source).map_err(|e| DemoError::Io {
        path: source.to_owned(),
        source: e,
    })?;
    let mut table: toml::Table = toml::from_str(&text).map_err(|e| DemoError::ConfigCopy {
        path: source.to_owned(),
        reason: e.to_string(),
    })?;
    let base = source.parent().unwrap_or(Path::new("."));
    absolutise(&mut table, base);
    edit(&mut table);
    let text = toml::to_string(&table).map_err(|e| DemoError::ConfigCopy {
        path: target.to_owned(),
        reason: e.to_string(),
    })?;
    std::fs::write(target, text).map_err(|e| DemoError::Io {
        path: target.to_owned(),
        source: e,
    })
}

fn absolutise(table: &mut toml::Table, base: &Path) {
    for (_, value) in table.iter_mut() {
        match value {
            toml::Value::String(text) => {
                if let Some(path) = referenced_file(text, base) {
                    *text = path.display().to_string();
                }
            }
            toml::Value::Table(inner) => absolutise(inner, base),
            _ => {}
        }
    }
}

fn referenced_file(text: &str, base: &Path) -> Option<PathBuf> {
    let path = Path::new(text);
    if path.is_absolute() || !text.ends_with(".toml") {
        return None;
    }
    let full = base.join(path);
    full.is_file().then(|| full.canonicalize().unwrap_or(full))
}

#[cfg(test)]
mod tests {
    use super::*;
    use vservo_test_support::ScratchDir;

    #[test]
    fn the_copies_use_the_namespace_bus_the_velocity_and_absolute_references() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/vservo.toml");
        let mut config = LauncherConfig::load(&root).expect("shipped vservo.toml");
        let dir = ScratchDir::new("demo", "configs");
        prepare(&mut config, &dir, "demo-ns", Some([1.5, 0.0, 0.0])).expect("copies");

        let cell = config
            .processes
            .iter()
            .find(|p| is_binary(p, CELL_BINARY))
            .expect("cell");
        assert_eq!(cell.config_for(true), dir.join("sim-cell.toml"));
        let copy: toml::Table =
            toml::from_str(&std::fs::read_to_string(dir.join("sim-cell.toml")).expect("read"))
                .expect("parse");
        assert_eq!(
            copy["cell"]["interface"].as_str(),
            Some("user:demo-ns-cell")
        );
        let velocity: Vec<f64> = copy["object"]["velocity"]
            .as_array()
            .expect("velocity")
            .iter()
            .filter_map(toml::Value::as_float)
            .collect();
        assert_eq!(velocity, [1.5, 0.0, 0.0]);
        let robot = copy["cell"]["robot"].as_str().expect("robot");
        assert!(
            Path::new(robot).is_absolute() && Path::new(robot).is_file(),
            "{robot}"
        );
        // The cell itself accepts the copy.
        vservo_sim::cell::CellConfig::load(dir.join("sim-cell.toml")).expect("cell config");

        let joints = config
            .processes
            .iter()
            .find(|p| is_binary(p, JOINTS_BINARY))
            .expect("joints");
        let copy: toml::Table =
            toml::from_str(&std::fs::read_to_string(joints.config_for(true)).expect("read"))
                .expect("parse");
        assert_eq!(copy["bus"]["interface"].as_str(), Some("user:demo-ns-cell"));
        assert!(Path::new(copy["joints"].as_str().expect("joints")).is_absolute());
    }
}
