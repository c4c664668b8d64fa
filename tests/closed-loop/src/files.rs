//! Per-test copies of the shipped configuration: the whole `config/` tree copied into a
//! temporary directory (so every relative path in it still resolves), then the cell file and
//! the joints-sim file moved onto the test's bus (a private user-space bus, or a SocketCAN
//! interface such as `vcan0`), and what a test asks for: the start view and goal, the whole
//! cell at another rate, time-outs that ride through a slow machine's stalls. Every other
//! value stays as shipped.

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::{HarnessError, workspace_root};
use vservo_joints::config::JointsConfig;

/// The CAN bus between the joint driver and the cell's simulated amplifiers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CellBus<'a> {
    /// A shared-memory user-space bus of the test's own (`user:clt-<pid>-<name>`): tests run
    /// side by side.
    PrivateUserBus,
    /// A SocketCAN interface (`vcan0`): the kernel's bus, visible to `candump`. One cell at
    /// a time per interface.
    SocketCan(&'a str),
}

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
    pub bus: CellBus<'a>,
    /// The rate of the whole cell (truth, frames, tracker and control period, bus cycle);
    /// `None`: as shipped (100 Hz). See [`CellFiles::write`] for what is scaled.
    pub rate_hz: Option<f64>,
    /// The longest stall of a process the cell must ride through (a TCG guest stalls for
    /// 70–150 ms now and then); `None`: the shipped time-outs. See [`CellFiles::write`].
    pub stall_tolerance: Option<Duration>,
    /// Where the process binaries are; `None`: [`crate::bin_dir`].
    pub bin_dir: Option<&'a Path>,
    /// Every process at the cell PC's SCHED_FIFO priority
    /// (`vservo_test_support::realtime::CELL_PC_PRIORITIES`) instead of the shipped normal
    /// scheduling: the cell as deployed, so that a busy CPU tests vservo and not the normal
    /// scheduler's fairness towards the load. [`CellSetup::named`] asks for it where this
    /// process may use SCHED_FIFO, unless `VSERVO_CLOSED_LOOP_REALTIME=0`.
    pub realtime: bool,
}

/// Whether [`CellSetup::named`] runs the cell at the cell PC's priorities.
pub fn realtime_by_default() -> bool {
    use vservo_test_support::realtime::{CELL_PC_PRIORITIES, sched_fifo_permitted};
    let highest = CELL_PC_PRIORITIES.iter().map(|(_, p)| *p).max().unwrap_or(1);
    std::env::var("VSERVO_CLOSED_LOOP_REALTIME").as_deref() != Ok("0")
        && sched_fifo_permitted(highest)
}

impl<'a> CellSetup<'a> {
    pub fn named(name: &'a str) -> Self {
        Self {
            name,
            start_object_in_camera: None,
            goal: None,
            bus: CellBus::PrivateUserBus,
            rate_hz: None,
            stall_tolerance: None,
            bin_dir: None,
            realtime: realtime_by_default(),
        }
    }
}

/// The written files; dropping it removes the directory.
#[derive(Debug)]
pub struct CellFiles {
    pub dir: PathBuf,
    pub vservo_toml: PathBuf,
    pub namespace: String,
    /// The amplifiers' interface as written: `user:<name>` or the SocketCAN name.
    pub bus: String,
    /// The goal the controller starts with (as written).
    pub goal: [f64; 6],
    /// The cell's rate as written (Hz).
    pub rate_hz: f64,
    /// How many times slower than shipped the cell runs (shipped rate / `rate_hz`): its
    /// periods are this much longer and its motion this much slower (slow motion).
    pub time_scale: f64,
    /// Where the launcher takes the process binaries from.
    pub bin_dir: PathBuf,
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

fn bad(path: &Path, message: impl Into<String>) -> HarnessError {
    HarnessError::Toml {
        path: path.to_owned(),
        message: message.into(),
    }
}

fn read_table(path: &Path) -> Result<toml::Table, HarnessError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    text.parse()
        .map_err(|error: toml::de::Error| bad(path, error.to_string()))
}

fn write_table(path: &Path, table: &toml::Table) -> Result<(), HarnessError> {
    let text = toml::to_string(table).map_err(|error| bad(path, error.to_string()))?;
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

fn as_number(value: &toml::Value) -> Option<f64> {
    value
        .as_float()
        .or_else(|| value.as_integer().map(|i| i as f64))
}

/// The table at `section` (`""`: the file's top level).
fn section_mut<'t>(table: &'t mut toml::Table, section: &str) -> Option<&'t mut toml::Table> {
    if section.is_empty() {
        Some(table)
    } else {
        table.get_mut(section)?.as_table_mut()
    }
}

/// `table[section][key]` through `change` (the old number to the new one), written back as
/// an integer if it was one. A missing key is left missing (its default follows the other
/// keys); `Ok(false)` then.
fn update(
    path: &Path,
    table: &mut toml::Table,
    section: &str,
    key: &str,
    change: impl FnOnce(f64) -> f64,
) -> Result<bool, HarnessError> {
    let Some(value) = section_mut(table, section).and_then(|s| s.get_mut(key)) else {
        return Ok(false);
    };
    let old =
        as_number(value).ok_or_else(|| bad(path, format!("{section}.{key} is not a number")))?;
    let new = change(old);
    *value = if value.is_integer() {
        let rounded = new.round();
        if (rounded - new).abs() > 1e-9 {
            return Err(bad(
                path,
                format!("{section}.{key} = {old} cannot become the whole number {new}"),
            ));
        }
        toml::Value::Integer(rounded as i64)
    } else {
        toml::Value::Float(new)
    };
    Ok(true)
}

/// As [`update`], for a key the file must have.
fn update_required(
    path: &Path,
    table: &mut toml::Table,
    section: &str,
    key: &str,
    change: impl FnOnce(f64) -> f64,
) -> Result<(), HarnessError> {
    if update(path, table, section, key, change)? {
        Ok(())
    } else {
        Err(bad(path, format!("{section}.{key} is missing")))
    }
}

fn number_at(table: &toml::Table, section: &str, key: &str) -> Option<f64> {
    let section = if section.is_empty() {
        table
    } else {
        table.get(section)?.as_table()?
    };
    as_number(section.get(key)?)
}

/// Every number of the array `table[key]` (if there is one) times `factor`.
fn scale_array(
    path: &Path,
    table: &mut toml::Table,
    key: &str,
    factor: f64,
) -> Result<(), HarnessError> {
    let Some(items) = table.get_mut(key).and_then(|v| v.as_array_mut()) else {
        return Ok(());
    };
    for item in items {
        let value = as_number(item).ok_or_else(|| bad(path, format!("{key} is not numbers")))?;
        *item = toml::Value::Float(value * factor);
    }
    Ok(())
}

fn array(values: &[f64; 6]) -> toml::Value {
    toml::Value::Array(values.iter().map(|v| toml::Value::Float(*v)).collect())
}

fn floats(value: Option<&toml::Value>) -> Option<[f64; 6]> {
    let items = value?.as_array()?;
    let mut out = [0.0; 6];
    for (slot, item) in out.iter_mut().zip(items) {
        *slot = as_number(item)?;
    }
    (items.len() == 6).then_some(out)
}

/// Readiness and stop time-outs of the launcher on a machine that stalls: bringing six
/// drives up over SDO and the first frames take seconds under TCG.
const SLOW_READY_TIMEOUT_S: f64 = 60.0;
const SLOW_STOP_TIMEOUT_S: f64 = 20.0;

impl CellFiles {
    /// Copies `config/` into `$TMPDIR/vservo-closed-loop-<pid>-<name>` and applies `setup`:
    ///
    /// - the bus: cell `cell.interface` and joints-sim `bus.interface`;
    /// - `rate_hz` (a factor k = shipped rate / new rate): cell `rate_hz`, camera-sim
    ///   `sim.frames_per_second`, tracker `tracker.period_s`, controller `loop.period_s`, the
    ///   joints file's `cycle_ms` and its `stream.fallback_grace_us`/`min_sync_spacing_us`
    ///   (× k); and the dynamics slowed alike (slow motion: each frame sees the image
    ///   motion, each cycle the joint motion, of the shipped rate, so the tracker's windows
    ///   stay as shipped): the laws' `gain` and `object_velocity_sigma` (÷ k), the
    ///   controller's `safety.velocity_scale` (÷ k) and `max_acceleration` (÷ k²), the
    ///   cell's `servo_lag_s` (× k). Counts of cycles and periods (`stale_cycles`,
    ///   `stale_periods`, `coast_frames`) stay, so their durations scale too;
    /// - `stall_tolerance` S: every supervision time-out a stall of S would trip is raised to
    ///   cover it — heartbeat consumers, `missing_tpdo_cycles`, each joint's
    ///   `following_error_timeout_ms`, the bring-up SDO and transition time-outs, the stale
    ///   stream (`stale_cycles`, `stop_after_ms`), the controller's `stale_periods`, the
    ///   camera's and tracker's `stall_timeout_ms`; the TPDO window becomes half a cycle (a
    ///   slow machine's drives answer late), and the launcher's readiness and stop time-outs
    ///   at least 60 s and 20 s. A restarted process comes back after the joint driver has
    ///   stopped the stream its death ended, as shipped (a 1 s restart back-off against a
    ///   stream stopped 250 ms after its last set point): the launcher's `restart_backoff_s`
    ///   is at least the controller's stale time plus the stream's stale and stop time plus S.
    pub fn write(setup: &CellSetup) -> Result<Self, HarnessError> {
        let unique = format!("clt-{}-{}", std::process::id(), setup.name);
        let dir = std::env::temp_dir().join(format!("vservo-closed-loop-{unique}"));
        if dir.exists() {
            std::fs::remove_dir_all(&dir).map_err(io(&dir))?;
        }
        copy_tree(&workspace_root().join("config"), &dir)?;
        let bus = match setup.bus {
            CellBus::PrivateUserBus => format!("user:{unique}"),
            CellBus::SocketCan(interface) => interface.to_owned(),
        };
        let mut files = Self {
            vservo_toml: dir.join("vservo.toml"),
            controller_toml: dir.join("controller.toml"),
            joints_toml: dir.join("joints/crs-a465.toml"),
            dir,
            namespace: unique.clone(),
            bus,
            goal: [0.0; 6],
            rate_hz: 0.0,
            time_scale: 1.0,
            bin_dir: setup.bin_dir.map_or_else(crate::bin_dir, Path::to_owned),
        };
        let bus = toml::Value::String(files.bus.clone());
        let dir = files.dir.clone();
        let path = |name: &str| dir.join(name);

        let cell_path = path("cell/sim-a465.toml");
        let mut cell = read_table(&cell_path)?;
        set(&mut cell, "cell", "interface", bus.clone());
        if let Some(w0) = setup.start_object_in_camera {
            set(&mut cell, "start", "object_in_camera", array(&w0));
        }
        let shipped_rate =
            number_at(&cell, "cell", "rate_hz").ok_or_else(|| bad(&cell_path, "cell.rate_hz"))?;
        let rate = setup.rate_hz.unwrap_or(shipped_rate);
        if !(rate.is_finite() && rate > 0.0) {
            return Err(bad(&cell_path, format!("a rate of {rate} Hz")));
        }
        // How much longer a period is than shipped.
        let k = shipped_rate / rate;
        update_required(&cell_path, &mut cell, "cell", "rate_hz", |_| rate)?;
        update(&cell_path, &mut cell, "cell", "servo_lag_s", |s| s * k)?;
        write_table(&cell_path, &cell)?;
        files.rate_hz = rate;
        files.time_scale = k;

        let joints_sim_path = path("joints-sim.toml");
        let mut joints_sim = read_table(&joints_sim_path)?;
        set(&mut joints_sim, "bus", "interface", bus);
        write_table(&joints_sim_path, &joints_sim)?;

        let joints_path = files.joints_toml.clone();
        let mut joints = read_table(&joints_path)?;
        update_required(&joints_path, &mut joints, "", "cycle_ms", |ms| ms * k)?;
        for key in ["fallback_grace_us", "min_sync_spacing_us"] {
            update(&joints_path, &mut joints, "stream", key, |us| us * k)?;
        }
        let cycle_ms = number_at(&joints, "", "cycle_ms").unwrap_or(1000.0 / rate);

        let camera_path = path("camera-sim.toml");
        let mut camera = read_table(&camera_path)?;
        update_required(
            &camera_path,
            &mut camera,
            "sim",
            "frames_per_second",
            |fps| fps / k,
        )?;

        let tracker_path = path("tracker.toml");
        let mut tracker = read_table(&tracker_path)?;
        update_required(&tracker_path, &mut tracker, "tracker", "period_s", |s| {
            s * k
        })?;

        let mut controller = read_table(&files.controller_toml)?;
        let controller_path = files.controller_toml.clone();
        update_required(&controller_path, &mut controller, "loop", "period_s", |s| {
            s * k
        })?;
        if let Some(goal) = setup.goal {
            set(&mut controller, "goal", "pose", array(&goal));
        }
        // Slow motion: the cell's dynamics k times slower, so that every frame sees the image
        // motion, and every cycle the joint motion, of the shipped rate.
        if let Some(law) = controller.get_mut("law").and_then(|l| l.as_table_mut()) {
            for kind in ["pbvs", "ibvs", "hvs"] {
                update(&controller_path, law, kind, "gain", |gain| gain / k)?;
            }
            scale_array(&controller_path, law, "object_velocity_sigma", 1.0 / k)?;
        }
        update_required(
            &controller_path,
            &mut controller,
            "safety",
            "velocity_scale",
            |scale| scale / k,
        )?;
        if let Some(safety) = controller.get_mut("safety").and_then(|s| s.as_table_mut()) {
            scale_array(&controller_path, safety, "max_acceleration", 1.0 / (k * k))?;
        }

        let mut launcher = read_table(&files.vservo_toml)?;
        if let Some(stall) = setup.stall_tolerance {
            let stall_ms = stall.as_secs_f64() * 1e3;
            let at_least = |minimum: f64| move |value: f64| value.max(minimum.ceil());
            let stall_cycles = (stall_ms / cycle_ms).ceil();
            for (section, key, minimum) in [
                ("heartbeat", "drive_consumer_ms", stall_ms),
                ("heartbeat", "master_consumer_ms", stall_ms),
                ("timeouts", "sdo_ms", stall_ms),
                ("timeouts", "transition_ms", stall_ms),
                ("timeouts", "missing_tpdo_cycles", stall_cycles),
                ("timeouts", "tpdo_window_ms", (cycle_ms / 2.0).floor()),
                ("stream", "stale_cycles", stall_cycles),
                ("stream", "stop_after_ms", stall_ms),
            ] {
                update_required(&joints_path, &mut joints, section, key, at_least(minimum))?;
            }
            for joint in joints
                .get_mut("joints")
                .and_then(|j| j.as_array_mut())
                .into_iter()
                .flatten()
                .filter_map(|j| j.as_table_mut())
            {
                update_required(
                    &joints_path,
                    joint,
                    "",
                    "following_error_timeout_ms",
                    at_least(stall_ms),
                )?;
            }
            let period_ms = number_at(&controller, "loop", "period_s").unwrap_or(0.0) * 1e3;
            update_required(
                &controller_path,
                &mut controller,
                "loop",
                "stale_periods",
                at_least((stall_ms / period_ms).ceil()),
            )?;
            update_required(
                &camera_path,
                &mut camera,
                "source",
                "stall_timeout_ms",
                at_least(stall_ms),
            )?;
            update_required(
                &tracker_path,
                &mut tracker,
                "service",
                "stall_timeout_ms",
                at_least(stall_ms),
            )?;
            // How long after a process dies the joint driver has stopped the stream at the
            // latest: the controller's stale time (a dead tracker), then the driver's stale
            // and stop time, and a stall on top.
            let stream_stopped_ms = number_at(&controller, "loop", "stale_periods").unwrap_or(0.0)
                * period_ms
                + number_at(&joints, "stream", "stale_cycles").unwrap_or(0.0) * cycle_ms
                + number_at(&joints, "stream", "stop_after_ms").unwrap_or(0.0)
                + stall_ms;
            for process in launcher
                .get_mut("process")
                .and_then(|p| p.as_array_mut())
                .into_iter()
                .flatten()
                .filter_map(|p| p.as_table_mut())
            {
                if let Some(backoff) = process.get("restart_backoff_s").and_then(as_number) {
                    let backoff = backoff.max((stream_stopped_ms / 1e3).ceil());
                    process.insert("restart_backoff_s".into(), toml::Value::Float(backoff));
                }
                for (key, minimum) in [
                    ("ready_timeout_s", SLOW_READY_TIMEOUT_S),
                    ("stop_timeout_s", SLOW_STOP_TIMEOUT_S),
                ] {
                    let value = process.get(key).and_then(as_number).unwrap_or(0.0);
                    process.insert(key.into(), toml::Value::Float(value.max(minimum)));
                }
            }
        }
        write_table(&joints_path, &joints)?;
        write_table(&camera_path, &camera)?;
        write_table(&tracker_path, &tracker)?;
        write_table(&controller_path, &controller)?;
        write_table(&files.vservo_toml, &launcher)?;
        if setup.realtime {
            files.set_cell_pc_priorities(&launcher)?;
        }

        files.goal = floats(
            controller
                .get("goal")
                .and_then(|goal| goal.as_table())
                .and_then(|goal| goal.get("pose")),
        )
        .ok_or_else(|| bad(&controller_path, "goal.pose is not 6 numbers"))?;
        Ok(files)
    }

    /// `[realtime] priority` of every process `vservo up --sim` starts (its `sim_config`, else
    /// its `config`) at the cell PC's.
    fn set_cell_pc_priorities(&self, launcher: &toml::Table) -> Result<(), HarnessError> {
        for process in launcher
            .get("process")
            .and_then(|p| p.as_array())
            .into_iter()
            .flatten()
            .filter_map(|p| p.as_table())
        {
            let name = process.get("name").and_then(|n| n.as_str()).unwrap_or("");
            let Some(priority) = vservo_test_support::realtime::cell_pc_priority(name) else {
                continue;
            };
            let Some(config) = process
                .get("sim_config")
                .or_else(|| process.get("config"))
                .and_then(|c| c.as_str())
            else {
                continue;
            };
            let path = self.dir.join(config);
            let mut table = read_table(&path)?;
            set(
                &mut table,
                "realtime",
                "priority",
                toml::Value::Integer(i64::from(priority)),
            );
            write_table(&path, &table)?;
        }
        Ok(())
    }

    /// The joint driver's configuration, from the copied joints file.
    pub fn joints_config(&self) -> Result<JointsConfig, HarnessError> {
        JointsConfig::load(&self.joints_toml).map_err(|error| HarnessError::Toml {
            path: self.joints_toml.clone(),
            message: error.to_string(),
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

#[cfg(test)]
mod tests {
    use super::*;

    fn tracker_priority(files: &CellFiles) -> Option<i64> {
        read_table(&files.dir.join("tracker.toml")).ok()?["realtime"]["priority"].as_integer()
    }

    #[test]
    fn a_slower_rate_and_a_stall_tolerance_rewrite_every_period_and_time_out_alike() {
        let files = CellFiles::write(&CellSetup {
            bus: CellBus::SocketCan("vcan0"),
            rate_hz: Some(25.0),
            stall_tolerance: Some(Duration::from_secs(1)),
            realtime: true,
            ..CellSetup::named("files-unit-test")
        })
        .unwrap();
        let table = |name: &str| read_table(&files.dir.join(name)).unwrap();
        let joints = table("joints/crs-a465.toml");
        let cell = table("cell/sim-a465.toml");
        assert_eq!(cell["cell"]["interface"].as_str(), Some("vcan0"));
        assert_eq!(
            table("joints-sim.toml")["bus"]["interface"].as_str(),
            Some("vcan0")
        );
        assert_eq!(number_at(&cell, "cell", "rate_hz"), Some(25.0));
        for (section, key, value) in [
            ("", "cycle_ms", 40.0),
            ("stream", "fallback_grace_us", 10_000.0),
            ("stream", "min_sync_spacing_us", 20_000.0),
            ("stream", "stale_cycles", 25.0),
            ("stream", "stop_after_ms", 1000.0),
            ("timeouts", "tpdo_window_ms", 20.0),
            ("timeouts", "missing_tpdo_cycles", 25.0),
            ("heartbeat", "drive_consumer_ms", 1000.0),
            ("heartbeat", "master_producer_ms", 50.0),
        ] {
            assert_eq!(
                number_at(&joints, section, key),
                Some(value),
                "{section}.{key}"
            );
        }
        assert_eq!(
            number_at(&table("camera-sim.toml"), "sim", "frames_per_second"),
            Some(25.0)
        );
        let controller = table("controller.toml");
        assert!((number_at(&controller, "loop", "period_s").unwrap() - 0.04).abs() < 1e-12);
        assert_eq!(number_at(&controller, "loop", "stale_periods"), Some(25.0));
        let tracker = table("tracker.toml");
        assert!((tracker["tracker"]["period_s"].as_float().unwrap() - 0.04).abs() < 1e-12);
        // Slow motion: image motion per frame as shipped, so the window margins as shipped.
        assert_eq!(
            tracker["tracker"]["window"]["margin_px"].as_float(),
            Some(12.0)
        );
        assert_eq!(number_at(&cell, "cell", "servo_lag_s"), Some(0.08));
        let law = controller["law"].as_table().unwrap();
        for kind in ["pbvs", "ibvs", "hvs"] {
            assert_eq!(number_at(law, kind, "gain"), Some(1.25), "{kind}");
        }
        assert_eq!(
            number_at(&controller, "safety", "velocity_scale"),
            Some(0.125)
        );
        let acceleration = &controller["safety"]["max_acceleration"].as_array().unwrap();
        assert_eq!(as_number(&acceleration[0]), Some(6.0 / 16.0));
        // The cell PC's priorities.
        assert_eq!(cell["realtime"]["priority"].as_integer(), Some(85));
        assert_eq!(
            table("joints-sim.toml")["realtime"]["priority"].as_integer(),
            Some(80)
        );
        assert_eq!(tracker_priority(&files), Some(60));
        // The launcher still reads the rewritten file.
        let launcher = vservo_launcher::LauncherConfig::load(&files.vservo_toml).unwrap();
        assert!(
            launcher
                .processes
                .iter()
                .all(|p| p.ready_timeout >= Duration::from_secs(60))
        );
        // Restarted after the stream is stopped: 1 s stale controller, 1 s stale stream, 1 s
        // stop, 1 s stall.
        let tracker = launcher.processes.iter().find(|p| p.name == "tracker");
        assert_eq!(
            tracker.map(|p| p.restart_backoff),
            Some(Duration::from_secs(4))
        );
    }
}
