//! What a test changes in the shipped configuration, as `vservo up --set` overrides on the
//! shipped files (nothing is copied): the cell's bus (a private user-space bus, or a
//! SocketCAN interface such as `vcan0`), the start view and goal, the whole cell at another
//! rate, time-outs that ride through a slow machine's stalls, the cell PC's priorities.
//! Every other value is as shipped.

use std::path::{Path, PathBuf};
use std::time::Duration;

use vservo_config::{Cell as CellDescription, Override};
use vservo_joints::config::JointsConfig;
use vservo_launcher::LauncherConfig;

use crate::{HarnessError, workspace_root};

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
    /// Unique within the test binary: names the namespace and the bus.
    pub name: &'a str,
    /// The object in the camera at power-on, W0 (cell `sim.start.object_in_camera`); `None`:
    /// as shipped, (0, 0, 30, 0, 0, 0).
    pub start_object_in_camera: Option<[f64; 6]>,
    /// The controller's goal at start-up (controller `goal.pose`); `None`: as shipped.
    pub goal: Option<[f64; 6]>,
    pub bus: CellBus<'a>,
    /// The rate of the whole cell (truth, frames, tracker and control period, bus cycle);
    /// `None`: as shipped (100 Hz). See [`CellSettings::new`] for what is scaled.
    pub rate_hz: Option<f64>,
    /// The longest stall of a process the cell must ride through (a TCG guest stalls for
    /// 70–150 ms now and then); `None`: the shipped time-outs. See [`CellSettings::new`].
    pub stall_tolerance: Option<Duration>,
    /// Where the process binaries are; `None`: [`crate::bin_dir`].
    pub bin_dir: Option<&'a Path>,
    /// Every process at the cell PC's SCHED_FIFO priority (`vservo up --realtime`: each
    /// process's `realtime_priority` of vservo.toml) instead of the shipped normal
    /// scheduling: the cell as deployed, so that a busy CPU tests vservo and not the normal
    /// scheduler's fairness towards the load. [`CellSetup::named`] asks for it where this
    /// process may use SCHED_FIFO, unless `VSERVO_CLOSED_LOOP_REALTIME=0`.
    pub realtime: bool,
}

/// Whether [`CellSetup::named`] runs the cell at the cell PC's priorities.
pub fn realtime_by_default() -> bool {
    std::env::var("VSERVO_CLOSED_LOOP_REALTIME").as_deref() != Ok("0")
        && LauncherConfig::load(&workspace_root().join("config/vservo.toml"))
            .is_ok_and(|launcher| launcher.realtime_permitted())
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

/// The shipped configuration and what a test sets on top of it.
#[derive(Debug, Clone)]
pub struct CellSettings {
    /// The shipped launcher file.
    pub vservo_toml: PathBuf,
    /// The launcher's configuration with the test's readiness, stop and restart times.
    pub launcher: LauncherConfig,
    /// `vservo up --set` overrides: `<process>.<key>=<value>`, `cell.<key>=<value>`.
    pub set: Vec<Override>,
    pub namespace: String,
    /// The amplifiers' interface: `user:<name>` or the SocketCAN name.
    pub bus: String,
    /// The goal the controller starts with.
    pub goal: [f64; 6],
    /// The cell's rate (Hz).
    pub rate_hz: f64,
    /// How many times slower than shipped the cell runs (shipped rate / `rate_hz`): its
    /// periods are this much longer and its motion this much slower (slow motion).
    pub time_scale: f64,
    /// Where the launcher takes the process binaries from.
    pub bin_dir: PathBuf,
    /// The controller's `safety.max_acceleration` as set (rad/s² per joint).
    pub max_acceleration: Vec<f64>,
    /// The joint interface as the joint driver reads it.
    pub joints: JointsConfig,
    /// `vservo up --realtime`: every process at its `realtime_priority`.
    pub realtime: bool,
}

fn toml_error(path: &Path, message: impl Into<String>) -> HarnessError {
    HarnessError::Toml {
        path: path.to_owned(),
        message: message.into(),
    }
}

/// A shipped process file's table, for reading the values the test scales.
fn shipped_table(path: &Path) -> Result<toml::Table, HarnessError> {
    let text = std::fs::read_to_string(path).map_err(|source| HarnessError::Io {
        path: path.to_owned(),
        source,
    })?;
    text.parse()
        .map_err(|error: toml::de::Error| toml_error(path, error.to_string()))
}

/// The number at dotted `key` of `table`.
fn number(table: &toml::Table, key: &str) -> Option<f64> {
    let mut value = table.get(key.split('.').next()?)?;
    for segment in key.split('.').skip(1) {
        value = value.as_table()?.get(segment)?;
    }
    value
        .as_float()
        .or_else(|| value.as_integer().map(|i| i as f64))
}

fn numbers(table: &toml::Table, key: &str) -> Option<Vec<f64>> {
    let mut value = table.get(key.split('.').next()?)?;
    for segment in key.split('.').skip(1) {
        value = value.as_table()?.get(segment)?;
    }
    value
        .as_array()?
        .iter()
        .map(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
        .collect()
}

fn floats(values: &[f64]) -> toml::Value {
    toml::Value::Array(values.iter().map(|v| toml::Value::Float(*v)).collect())
}

/// Whole milliseconds (or cycles) for an integer key: rounded up.
fn whole(value: f64) -> toml::Value {
    toml::Value::Integer(value.ceil() as i64)
}

/// Readiness and stop time-outs of the launcher on a machine that stalls: bringing six
/// drives up over SDO and the first frames take seconds under TCG.
const SLOW_READY_TIMEOUT: Duration = Duration::from_secs(60);
const SLOW_STOP_TIMEOUT: Duration = Duration::from_secs(20);

impl CellSettings {
    /// The overrides of `setup` on the shipped `config/`:
    ///
    /// - the bus: the cell's `bus.interface`;
    /// - `rate_hz` (a factor k = shipped rate / new rate): the cell's `sim.rate_hz`, the
    ///   camera's `sim.frames_per_second`, the tracker's `tracker.period_s`, the controller's
    ///   `loop.period_s`, the cell's `drives.cycle_ms` (× k); and the dynamics slowed alike (slow
    ///   motion: each frame sees the image motion, each cycle the joint motion, of the
    ///   shipped rate, so the tracker's windows stay as shipped): the laws' `gain` and
    ///   `object_velocity_sigma` (÷ k), the controller's `safety.velocity_scale` (÷ k) and
    ///   `max_acceleration` (÷ k²), the cell's `sim.servo_lag_s` (× k). Counts of cycles and
    ///   periods (`stale_cycles`, `stale_periods`, `coast_frames`) stay, so their durations
    ///   scale too;
    /// - `stall_tolerance` S: every supervision time-out a stall of S would trip is raised to
    ///   cover it — the drives' heartbeat consumers, `missing_tpdo_cycles`, each joint's
    ///   `following_error_timeout_ms`, the bring-up SDO and transition time-outs, the stale
    ///   stream (`stale_cycles`, `stop_after_ms`), the controller's `stale_periods`, the
    ///   camera's and tracker's `stall_timeout_ms`; the TPDO window becomes half a cycle (a
    ///   slow machine's drives answer late), and the launcher's readiness and stop time-outs
    ///   at least 60 s and 20 s. A restarted process comes back after the joint driver has
    ///   stopped the stream its death ended, as shipped (a 1 s restart back-off against a
    ///   stream stopped 250 ms after its last set point): the launcher's restart back-off is
    ///   at least the controller's stale time plus the stream's stale and stop time plus S;
    /// - `realtime`: `vservo up --realtime` (each process's `realtime_priority`).
    pub fn new(setup: &CellSetup) -> Result<Self, HarnessError> {
        let config = workspace_root().join("config");
        let unique = format!("clt-{}-{}", std::process::id(), setup.name);
        let vservo_toml = config.join("vservo.toml");
        let mut launcher = LauncherConfig::load(&vservo_toml)?;
        let cell_path = launcher
            .cell_for(true)
            .ok_or_else(|| toml_error(&vservo_toml, "sim_cell is missing"))?
            .to_owned();
        let cell = CellDescription::load(&cell_path, &[])?;
        let sim = cell
            .sim
            .clone()
            .ok_or_else(|| toml_error(&cell_path, "the simulated cell has no [sim]"))?;
        let file_of = |name: &str| -> Result<PathBuf, HarnessError> {
            launcher
                .processes
                .iter()
                .find(|p| p.name == name)
                .map(|p| p.config_for(true).to_owned())
                .ok_or_else(|| toml_error(&vservo_toml, format!("no process {name:?}")))
        };
        let camera_path = file_of("camera")?;
        let camera = shipped_table(&camera_path)?;
        let tracker_path = file_of("tracker")?;
        let tracker = shipped_table(&tracker_path)?;
        let controller_path = file_of("controller")?;
        let controller = shipped_table(&controller_path)?;
        let need = |table: &toml::Table, path: &Path, key: &str| {
            number(table, key).ok_or_else(|| toml_error(path, format!("{key} is missing")))
        };

        let bus = match setup.bus {
            CellBus::PrivateUserBus => format!("user:{unique}"),
            CellBus::SocketCan(interface) => interface.to_owned(),
        };
        let rate = setup.rate_hz.unwrap_or(sim.rate_hz);
        if !(rate.is_finite() && rate > 0.0) {
            return Err(toml_error(&cell_path, format!("a rate of {rate} Hz")));
        }
        // How much longer a period is than shipped.
        let k = sim.rate_hz / rate;
        let shipped = &cell.joints;
        let cycle_ms = shipped.cycle_ms as f64 * k;
        let mut set = vec![
            Override::new("cell.bus.interface", bus.clone()),
            Override::new("cell.sim.rate_hz", rate),
            Override::new("cell.drives.cycle_ms", whole(cycle_ms)),
        ];
        if let Some(lag) = sim.servo_lag_s {
            set.push(Override::new("cell.sim.servo_lag_s", lag * k));
        }
        if let Some(w0) = setup.start_object_in_camera {
            set.push(Override::new(
                "cell.sim.start.object_in_camera",
                floats(&w0),
            ));
        }
        let fps = need(&camera, &camera_path, "sim.frames_per_second")?;
        set.push(Override::new(
            "camera.sim.frames_per_second",
            whole(fps / k),
        ));
        let tracker_period = need(&tracker, &tracker_path, "tracker.period_s")?;
        set.push(Override::new(
            "tracker.tracker.period_s",
            tracker_period * k,
        ));
        let period_s = need(&controller, &controller_path, "loop.period_s")? * k;
        set.push(Override::new("controller.loop.period_s", period_s));
        let goal = match setup.goal {
            Some(goal) => {
                set.push(Override::new("controller.goal.pose", floats(&goal)));
                goal
            }
            None => numbers(&controller, "goal.pose")
                .and_then(|pose| pose.try_into().ok())
                .ok_or_else(|| toml_error(&controller_path, "goal.pose is not 6 numbers"))?,
        };
        // Slow motion: the cell's dynamics k times slower, so that every frame sees the image
        // motion, and every cycle the joint motion, of the shipped rate.
        for law in ["pbvs", "ibvs", "hvs"] {
            let key = format!("law.{law}.gain");
            if let Some(gain) = number(&controller, &key) {
                set.push(Override::new(&format!("controller.{key}"), gain / k));
            }
        }
        if let Some(sigma) = numbers(&controller, "law.object_velocity_sigma") {
            let scaled: Vec<f64> = sigma.iter().map(|s| s / k).collect();
            set.push(Override::new(
                "controller.law.object_velocity_sigma",
                floats(&scaled),
            ));
        }
        let scale = need(&controller, &controller_path, "safety.velocity_scale")?;
        set.push(Override::new("controller.safety.velocity_scale", scale / k));
        let max_acceleration: Vec<f64> = numbers(&controller, "safety.max_acceleration")
            .ok_or_else(|| toml_error(&controller_path, "safety.max_acceleration"))?
            .iter()
            .map(|a| a / (k * k))
            .collect();
        set.push(Override::new(
            "controller.safety.max_acceleration",
            floats(&max_acceleration),
        ));

        if let Some(stall) = setup.stall_tolerance {
            let stall_ms = stall.as_secs_f64() * 1e3;
            let stall_cycles = (stall_ms / cycle_ms).ceil();
            let at_least = |shipped: f64, minimum: f64| whole(shipped.max(minimum));
            let timeouts = &shipped.timeouts;
            let heartbeat = &shipped.heartbeat;
            let stream = &shipped.stream;
            let stale_cycles = (stream.stale_cycles as f64).max(stall_cycles);
            let stop_after_ms = (stream.stop_after_ms as f64).max(stall_ms);
            for (key, shipped, minimum) in [
                (
                    "heartbeat.drive_consumer_ms",
                    f64::from(heartbeat.drive_consumer_ms),
                    stall_ms,
                ),
                (
                    "heartbeat.master_consumer_ms",
                    f64::from(heartbeat.master_consumer_ms),
                    stall_ms,
                ),
                ("timeouts.sdo_ms", timeouts.sdo_ms as f64, stall_ms),
                (
                    "timeouts.transition_ms",
                    timeouts.transition_ms as f64,
                    stall_ms,
                ),
                (
                    "timeouts.missing_tpdo_cycles",
                    f64::from(timeouts.missing_tpdo_cycles),
                    stall_cycles,
                ),
                (
                    "timeouts.tpdo_window_ms",
                    timeouts.tpdo_window_ms as f64,
                    (cycle_ms / 2.0).floor(),
                ),
                ("stream.stale_cycles", stale_cycles, 0.0),
                ("stream.stop_after_ms", stop_after_ms, 0.0),
            ] {
                set.push(Override::new(
                    &format!("cell.drives.{key}"),
                    at_least(shipped, minimum),
                ));
            }
            for (i, joint) in shipped.joints.iter().enumerate() {
                set.push(Override::new(
                    &format!("cell.drives.joints[{i}].following_error_timeout_ms"),
                    at_least(f64::from(joint.following_error_timeout_ms), stall_ms),
                ));
            }
            let period_ms = period_s * 1e3;
            let stale_periods = need(&controller, &controller_path, "loop.stale_periods")?
                .max((stall_ms / period_ms).ceil());
            set.push(Override::new(
                "controller.loop.stale_periods",
                whole(stale_periods),
            ));
            for (process, table, path) in [
                ("camera", &camera, &camera_path),
                ("tracker", &tracker, &tracker_path),
            ] {
                let key = if process == "camera" {
                    "source.stall_timeout_ms"
                } else {
                    "service.stall_timeout_ms"
                };
                let shipped = need(table, path, key)?;
                set.push(Override::new(
                    &format!("{process}.{key}"),
                    at_least(shipped, stall_ms),
                ));
            }
            // How long after a process dies the joint driver has stopped the stream at the
            // latest: the controller's stale time (a dead tracker), then the driver's stale
            // and stop time, and a stall on top.
            let stream_stopped = Duration::from_secs_f64(
                (stale_periods * period_ms + stale_cycles * cycle_ms + stop_after_ms + stall_ms)
                    / 1e3,
            );
            for process in &mut launcher.processes {
                if !process.restart_backoff.is_zero() {
                    process.restart_backoff = process.restart_backoff.max(Duration::from_secs(
                        stream_stopped.as_secs_f64().ceil() as u64,
                    ));
                }
                process.ready_timeout = process.ready_timeout.max(SLOW_READY_TIMEOUT);
                process.stop_timeout = process.stop_timeout.max(SLOW_STOP_TIMEOUT);
            }
        }
        let cell_set: Vec<Override> = set.iter().filter_map(|o| o.strip_prefix("cell")).collect();
        let joints = CellDescription::load(&cell_path, &cell_set)?.joints;
        Ok(Self {
            vservo_toml,
            launcher,
            set,
            namespace: unique,
            bus,
            goal,
            rate_hz: rate,
            time_scale: k,
            bin_dir: setup.bin_dir.map_or_else(crate::bin_dir, Path::to_owned),
            max_acceleration,
            joints,
            realtime: setup.realtime,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn value_of(settings: &CellSettings, key: &str) -> Option<toml::Value> {
        settings
            .set
            .iter()
            .find(|o| o.key == key)
            .map(|o| o.value.clone())
    }

    #[test]
    fn a_slower_rate_and_a_stall_tolerance_set_every_period_and_time_out_alike() {
        let settings = CellSettings::new(&CellSetup {
            bus: CellBus::SocketCan("vcan0"),
            rate_hz: Some(25.0),
            stall_tolerance: Some(Duration::from_secs(1)),
            realtime: true,
            ..CellSetup::named("settings-unit-test")
        })
        .unwrap();
        // Every process accepts its overrides, and the launcher every key's process.
        let config = workspace_root().join("config");
        let cell_set: Vec<Override> = settings
            .set
            .iter()
            .filter_map(|o| o.strip_prefix("cell"))
            .collect();
        let cell = CellDescription::load(&config.join("cells/sim-a465.toml"), &cell_set).unwrap();
        assert_eq!(cell.interface, "vcan0");
        let sim = cell.sim.as_ref().unwrap();
        assert_eq!(sim.rate_hz, 25.0);
        assert_eq!(sim.servo_lag_s, Some(0.08));
        let joints = &settings.joints;
        assert_eq!(joints.cycle_ms, 20);
        assert_eq!(joints.stream.stale_cycles, 50);
        assert_eq!(joints.stream.stop_after_ms, 1000);
        assert_eq!(joints.timeouts.tpdo_window_ms, 10);
        assert_eq!(joints.timeouts.missing_tpdo_cycles, 50);
        assert_eq!(joints.heartbeat.drive_consumer_ms, 1000);
        assert_eq!(joints.heartbeat.master_producer_ms, 50);
        assert!(
            joints
                .joints
                .iter()
                .all(|j| j.following_error_timeout_ms == 1000)
        );
        assert_eq!(
            value_of(&settings, "camera.sim.frames_per_second"),
            Some(toml::Value::Integer(25))
        );
        assert_eq!(
            value_of(&settings, "controller.loop.stale_periods"),
            Some(toml::Value::Integer(25))
        );
        assert_eq!(
            value_of(&settings, "controller.law.pbvs.gain"),
            Some(toml::Value::Float(1.25))
        );
        assert_eq!(
            value_of(&settings, "controller.safety.velocity_scale"),
            Some(toml::Value::Float(0.125))
        );
        assert_eq!(settings.max_acceleration[0], 6.0 / 16.0);
        assert!(settings.realtime);
        let plan = vservo_launcher::Plan::new(
            &settings.launcher,
            &vservo_launcher::UpOptions {
                sim: true,
                namespace: Some(settings.namespace.clone()),
                bin_dir: Some(std::env::temp_dir()),
                set: settings.set.clone(),
                realtime: settings.realtime,
            },
        );
        // The binaries are not needed for this test, only the keys: a missing binary is the
        // first error if every override named a known process.
        assert!(
            matches!(
                plan,
                Err(vservo_launcher::LaunchError::BinaryNotFound { .. })
            ),
            "{plan:?}"
        );
        assert!(
            settings
                .launcher
                .processes
                .iter()
                .all(|p| p.ready_timeout >= Duration::from_secs(60))
        );
        // Restarted after the stream is stopped: 1 s stale controller, 1 s stale stream, 1 s
        // stop, 1 s stall.
        let tracker = settings
            .launcher
            .processes
            .iter()
            .find(|p| p.name == "tracker");
        assert_eq!(
            tracker.map(|p| p.restart_backoff),
            Some(Duration::from_secs(4))
        );
    }
}
