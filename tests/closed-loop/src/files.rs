//! Per-test copies of the shipped configuration: the whole `config/` tree copied into a
//! temporary directory (so every relative path in it still resolves), then the cell file and
//! the joints-sim file moved onto a private user-space bus, and the start view and goal set
//! when a test asks for them. Every other value stays as shipped.

use std::path::{Path, PathBuf};

use crate::{HarnessError, workspace_root};

/// What a test changes in the shipped configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellSetup<'a> {
    /// Unique within the test binary: names the namespace, the bus and the directory.
    pub name: &'a str,
    /// The object in the camera at power-on, W0 (cell `start.object_in_camera`); `None`:
    /// as shipped, (0, 0, 30, 0, 0, 0).
    pub start_object_in_camera: Option<[f64; 6]>,
    /// The controller's goal at start-up (controller `goal.pose`); `None`: as shipped.
    pub goal: Option<[f64; 6]>,
}

impl<'a> CellSetup<'a> {
    pub fn named(name: &'a str) -> Self {
        Self {
            name,
            start_object_in_camera: None,
            goal: None,
        }
    }
}

/// The joint driver's per-joint limits and cycle (from the copied joints file).
#[derive(Debug, Clone, PartialEq)]
pub struct JointLimits {
    pub cycle_s: f64,
    pub max_velocity: Vec<f64>,
    /// `[stream] stale_cycles`, `stop_after_ms`.
    pub stale_cycles: u32,
    pub stop_after_ms: f64,
    /// `[timeouts] tpdo_window_ms`: how long after a SYNC the states are sampled at most.
    pub tpdo_window_ms: f64,
}

/// The written files; dropping it removes the directory.
#[derive(Debug)]
pub struct CellFiles {
    pub dir: PathBuf,
    pub vservo_toml: PathBuf,
    pub namespace: String,
    /// `user:<name>`.
    pub bus: String,
    /// The goal the controller starts with (as written).
    pub goal: [f64; 6],
    pub controller_toml: PathBuf,
    pub joints_toml: PathBuf,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> HarnessError + '_ {
    move |source| HarnessError::Io {
        path: path.to_owned(),
        source,
    }
}

fn copy_tree(from: &Path, to: &Path) -> Result<(), HarnessError> {
    std::fs::create_dir_all(to).map_err(io(to))?;
    for entry in std::fs::read_dir(from).map_err(io(from))? {
        let entry = entry.map_err(io(from))?;
        let source = entry.path();
        let target = to.join(entry.file_name());
        if source.is_dir() {
            copy_tree(&source, &target)?;
        } else {
            std::fs::copy(&source, &target).map_err(io(&source))?;
        }
    }
    Ok(())
}

fn read_table(path: &Path) -> Result<toml::Table, HarnessError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    text.parse()
        .map_err(|error: toml::de::Error| HarnessError::Toml {
            path: path.to_owned(),
            message: error.to_string(),
        })
}

fn write_table(path: &Path, table: &toml::Table) -> Result<(), HarnessError> {
    let text = toml::to_string(table).map_err(|error| HarnessError::Toml {
        path: path.to_owned(),
        message: error.to_string(),
    })?;
    std::fs::write(path, text).map_err(io(path))
}

/// Sets `table[section][key] = value`, creating the section when missing.
fn set(table: &mut toml::Table, section: &str, key: &str, value: toml::Value) {
    let entry = table
        .entry(section)
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if let toml::Value::Table(section) = entry {
        section.insert(key.to_owned(), value);
    }
}

fn array(values: &[f64; 6]) -> toml::Value {
    toml::Value::Array(values.iter().map(|v| toml::Value::Float(*v)).collect())
}

fn floats(value: Option<&toml::Value>) -> Option<[f64; 6]> {
    let items = value?.as_array()?;
    let mut out = [0.0; 6];
    for (slot, item) in out.iter_mut().zip(items) {
        *slot = item
            .as_float()
            .or_else(|| item.as_integer().map(|i| i as f64))?;
    }
    (items.len() == 6).then_some(out)
}

impl CellFiles {
    /// Copies `config/` into `$TMPDIR/vservo-closed-loop-<pid>-<name>` and applies `setup`.
    pub fn write(setup: &CellSetup) -> Result<Self, HarnessError> {
        let unique = format!("clt-{}-{}", std::process::id(), setup.name);
        let dir = std::env::temp_dir().join(format!("vservo-closed-loop-{unique}"));
        if dir.exists() {
            std::fs::remove_dir_all(&dir).map_err(io(&dir))?;
        }
        copy_tree(&workspace_root().join("config"), &dir)?;
        let mut files = Self {
            vservo_toml: dir.join("vservo.toml"),
            controller_toml: dir.join("controller.toml"),
            joints_toml: dir.join("joints/crs-a465.toml"),
            dir,
            namespace: unique.clone(),
            bus: format!("user:{unique}"),
            goal: [0.0; 6],
        };
        let bus = toml::Value::String(files.bus.clone());

        let cell_path = files.dir.join("cell/sim-a465.toml");
        let mut cell = read_table(&cell_path)?;
        set(&mut cell, "cell", "interface", bus.clone());
        if let Some(w0) = setup.start_object_in_camera {
            set(&mut cell, "start", "object_in_camera", array(&w0));
        }
        write_table(&cell_path, &cell)?;

        let joints_path = files.dir.join("joints-sim.toml");
        let mut joints = read_table(&joints_path)?;
        set(&mut joints, "bus", "interface", bus);
        write_table(&joints_path, &joints)?;

        let mut controller = read_table(&files.controller_toml)?;
        if let Some(goal) = setup.goal {
            set(&mut controller, "goal", "pose", array(&goal));
            write_table(&files.controller_toml, &controller)?;
        }
        let goal = floats(
            controller
                .get("goal")
                .and_then(|goal| goal.as_table())
                .and_then(|goal| goal.get("pose")),
        )
        .ok_or_else(|| HarnessError::Toml {
            path: files.controller_toml.clone(),
            message: "goal.pose is not 6 numbers".into(),
        })?;
        files.goal = goal;
        Ok(files)
    }

    /// The joint driver's limits, from the copied joints file.
    pub fn joint_limits(&self) -> Result<JointLimits, HarnessError> {
        let table = read_table(&self.joints_toml)?;
        let bad = |message: &str| HarnessError::Toml {
            path: self.joints_toml.clone(),
            message: message.to_owned(),
        };
        let number = |value: Option<&toml::Value>| {
            value.and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
        };
        let cycle_ms = number(table.get("cycle_ms")).ok_or_else(|| bad("cycle_ms"))?;
        let stream = table
            .get("stream")
            .and_then(|s| s.as_table())
            .ok_or_else(|| bad("[stream]"))?;
        let max_velocity = table
            .get("joints")
            .and_then(|j| j.as_array())
            .ok_or_else(|| bad("[[joints]]"))?
            .iter()
            .map(|joint| number(joint.get("max_velocity")))
            .collect::<Option<Vec<f64>>>()
            .ok_or_else(|| bad("joints.max_velocity"))?;
        Ok(JointLimits {
            cycle_s: cycle_ms / 1000.0,
            max_velocity,
            stale_cycles: number(stream.get("stale_cycles")).ok_or_else(|| bad("stale_cycles"))?
                as u32,
            stop_after_ms: number(stream.get("stop_after_ms"))
                .ok_or_else(|| bad("stop_after_ms"))?,
            tpdo_window_ms: number(table.get("timeouts").and_then(|t| t.get("tpdo_window_ms")))
                .ok_or_else(|| bad("timeouts.tpdo_window_ms"))?,
        })
    }

    /// The controller's `[safety] max_acceleration` (rad/s² per joint).
    pub fn controller_max_acceleration(&self) -> Result<Vec<f64>, HarnessError> {
        let table = read_table(&self.controller_toml)?;
        table
            .get("safety")
            .and_then(|s| s.get("max_acceleration"))
            .and_then(|a| a.as_array())
            .and_then(|a| {
                a.iter()
                    .map(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
                    .collect::<Option<Vec<f64>>>()
            })
            .ok_or_else(|| HarnessError::Toml {
                path: self.controller_toml.clone(),
                message: "safety.max_acceleration".into(),
            })
    }
}

impl Drop for CellFiles {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}
