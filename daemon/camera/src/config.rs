//! The camera process's configuration file (docs/camera.md), checked on load: every error
//! names the file and the key.

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;
use vservo_camera::{AtEnd, CameraConfig, FileSourceConfig, PixelFormat, ReplayRate};
use vservo_config::Cell;
use vservo_runtime::RealtimeConfig;
use vservo_runtime::config_file::{Overrides, ProcessFile};

use crate::RenderedSource;

/// Errors name the file and the key (shared by every process's configuration).
pub use vservo_runtime::ConfigFileError as ConfigError;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceKindConfig {
    V4l2,
    File,
    Sim,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    service: RawService,
    source: RawSource,
    v4l2: Option<RawV4l2>,
    file: Option<RawFileSource>,
    sim: Option<RawSimSource>,
    #[serde(default)]
    realtime: RealtimeConfig,
}

#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawService {
    #[serde(default = "default_namespace")]
    namespace: String,
    #[serde(default = "default_node_name")]
    node_name: String,
    #[serde(default)]
    source_id: u32,
    #[serde(default)]
    wait_for_subscribers: usize,
    #[serde(default = "default_subscriber_patience_ms")]
    subscriber_patience_ms: u64,
}

fn default_namespace() -> String {
    vservo_messages::DEFAULT_NAMESPACE.to_owned()
}

fn default_node_name() -> String {
    "camera".to_owned()
}

fn default_subscriber_patience_ms() -> u64 {
    10_000
}

#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSource {
    kind: SourceKindConfig,
    #[serde(default = "default_stall_timeout_ms")]
    stall_timeout_ms: u64,
}

fn default_stall_timeout_ms() -> u64 {
    200
}

#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawV4l2 {
    device: PathBuf,
    frames_per_second: u32,
    #[serde(default = "default_formats")]
    formats: Vec<String>,
    #[serde(default = "default_buffers")]
    buffers: u32,
}

fn default_formats() -> Vec<String> {
    vec!["GREY".to_owned(), "YUYV".to_owned()]
}

fn default_buffers() -> u32 {
    4
}

#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFileSource {
    directory: PathBuf,
    /// Absent: the recorded rate.
    frames_per_second: Option<u32>,
    #[serde(default)]
    repeat: bool,
}

#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSimSource {
    #[serde(default = "default_sim_rate")]
    frames_per_second: u32,
}

fn default_sim_rate() -> u32 {
    100
}

/// Which frame source, with its settings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SourceConfig {
    /// A V4L2 device, captured at the cell camera's resolution.
    V4l2 {
        device: PathBuf,
        camera: CameraConfig,
    },
    File(FileSourceConfig),
    /// Frames rendered from the simulated cell's truth (the scene of [`DriverConfig::cell`],
    /// checked on load by the binary's [`RenderedSource`]).
    Sim {
        frames_per_second: u32,
    },
}

/// The checked configuration of the camera process.
#[derive(Debug, Clone)]
pub struct DriverConfig {
    pub namespace: String,
    pub node_name: String,
    pub source_id: u32,
    /// Start capturing only when this many subscribers are connected (0: at once).
    pub wait_for_subscribers: usize,
    /// How long to wait for them before giving up.
    pub subscriber_patience: Duration,
    /// No frame within this is a stall.
    pub stall_timeout: Duration,
    pub source: SourceConfig,
    pub realtime: RealtimeConfig,
    /// The cell description: the camera's resolution, and the scene a rendered source shows.
    pub cell: Cell,
}

/// Why a binary without a rendered source refuses `kind = "sim"`.
const NO_RENDERED_SOURCE: &str = "\"sim\" (frames rendered from the simulated cell's truth) is the source of `vservo-sim-camera`, the simulated cell's camera; this binary has the \"v4l2\" and \"file\" sources";

impl DriverConfig {
    /// Reads and checks `path` and the cell it names, with `overrides`; relative paths inside
    /// it are relative to its directory. `rendered`: the binary's `sim` source, which checks
    /// the cell's scene; without one, `kind = "sim"` is an error naming `source.kind`.
    pub fn load(
        path: impl AsRef<Path>,
        overrides: &Overrides,
        rendered: Option<&dyn RenderedSource>,
    ) -> Result<Self, ConfigError> {
        Self::from_file(ProcessFile::read(path.as_ref(), overrides)?, rendered)
    }

    /// Parses `text` as if read from `path` (see [`DriverConfig::load`]).
    pub fn parse(
        text: &str,
        path: &Path,
        overrides: &Overrides,
        rendered: Option<&dyn RenderedSource>,
    ) -> Result<Self, ConfigError> {
        Self::from_file(ProcessFile::parse(text, path, overrides)?, rendered)
    }

    fn from_file(
        file: ProcessFile<RawFile>,
        rendered: Option<&dyn RenderedSource>,
    ) -> Result<Self, ConfigError> {
        let ProcessFile {
            document,
            file: raw,
            cell,
        } = file;
        let invalid = |key: &str, problem: String| document.invalid(key, problem);
        let base = document.path().parent().unwrap_or(Path::new("."));

        document.check_service(&raw.service.namespace, &raw.service.node_name)?;
        if raw.source.stall_timeout_ms == 0 {
            return Err(invalid(
                "source.stall_timeout_ms",
                "must be at least 1".into(),
            ));
        }
        let max_subscribers = vservo_messages::FRAME_QOS.max_subscribers;
        if raw.service.wait_for_subscribers > max_subscribers {
            return Err(invalid(
                "service.wait_for_subscribers",
                format!("the frame service allows at most {max_subscribers} subscribers"),
            ));
        }

        let source = match raw.source.kind {
            SourceKindConfig::V4l2 => {
                let v4l2 = raw.v4l2.ok_or_else(|| {
                    invalid("v4l2", "source.kind = \"v4l2\" needs a [v4l2] table".into())
                })?;
                if v4l2.frames_per_second == 0 {
                    return Err(invalid(
                        "v4l2.frames_per_second",
                        "must be at least 1".into(),
                    ));
                }
                if !(2..=32).contains(&v4l2.buffers) {
                    return Err(invalid("v4l2.buffers", "must be 2..=32".into()));
                }
                let mut formats = Vec::new();
                for name in &v4l2.formats {
                    formats.push(match name.as_str() {
                        "GREY" => PixelFormat::Grey,
                        "YUYV" => PixelFormat::Yuyv,
                        other => {
                            return Err(invalid(
                                "v4l2.formats",
                                format!("unknown format {other:?} (GREY or YUYV)"),
                            ));
                        }
                    });
                }
                if formats.is_empty() {
                    return Err(invalid("v4l2.formats", "list at least one format".into()));
                }
                SourceConfig::V4l2 {
                    device: v4l2.device,
                    camera: CameraConfig {
                        width: cell.camera.intrinsics.resolution[0],
                        height: cell.camera.intrinsics.resolution[1],
                        frame_interval: (1, v4l2.frames_per_second),
                        formats,
                        buffers: v4l2.buffers,
                    },
                }
            }
            SourceKindConfig::File => {
                let file = raw.file.ok_or_else(|| {
                    invalid("file", "source.kind = \"file\" needs a [file] table".into())
                })?;
                let rate = match file.frames_per_second {
                    None => ReplayRate::Recorded,
                    Some(0) => {
                        return Err(invalid(
                            "file.frames_per_second",
                            "must be at least 1".into(),
                        ));
                    }
                    Some(fps) => ReplayRate::FramesPerSecond(fps),
                };
                SourceConfig::File(FileSourceConfig {
                    directory: base.join(file.directory),
                    rate,
                    at_end: if file.repeat {
                        AtEnd::Loop
                    } else {
                        AtEnd::Stop
                    },
                })
            }
            SourceKindConfig::Sim => {
                let Some(rendered) = rendered else {
                    return Err(invalid("source.kind", NO_RENDERED_SOURCE.into()));
                };
                let sim = raw.sim.ok_or_else(|| {
                    invalid("sim", "source.kind = \"sim\" needs a [sim] table".into())
                })?;
                if sim.frames_per_second == 0 {
                    return Err(invalid(
                        "sim.frames_per_second",
                        "must be at least 1".into(),
                    ));
                }
                rendered.check_scene(&cell)?;
                SourceConfig::Sim {
                    frames_per_second: sim.frames_per_second,
                }
            }
        };

        if let Err((key, problem)) = raw.realtime.check() {
            return Err(invalid(key, problem));
        }

        Ok(Self {
            namespace: raw.service.namespace,
            node_name: raw.service.node_name,
            source_id: raw.service.source_id,
            wait_for_subscribers: raw.service.wait_for_subscribers,
            subscriber_patience: Duration::from_millis(raw.service.subscriber_patience_ms),
            stall_timeout: Duration::from_millis(raw.source.stall_timeout_ms),
            source,
            realtime: raw.realtime,
            cell,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config")
    }

    /// The shipped simulated cell.
    fn with_cell() -> Overrides {
        Overrides {
            cell: Some(config_dir().join("cells/sim-a465.toml")),
            set: Vec::new(),
        }
    }

    const FILE_CONFIG: &str = r#"
[service]
namespace = "test"
wait_for_subscribers = 1

[source]
kind = "file"
stall_timeout_ms = 50

[file]
directory = "frames"
frames_per_second = 100
"#;

    #[test]
    fn a_file_source_config_resolves_the_directory_next_to_the_file() {
        let config = DriverConfig::parse(
            FILE_CONFIG,
            Path::new("/etc/vservo/camera.toml"),
            &with_cell(),
            None,
        )
        .unwrap();
        assert_eq!(config.namespace, "test");
        assert_eq!(config.stall_timeout, Duration::from_millis(50));
        assert_eq!(
            config.source,
            SourceConfig::File(FileSourceConfig {
                directory: PathBuf::from("/etc/vservo/frames"),
                rate: ReplayRate::FramesPerSecond(100),
                at_end: AtEnd::Stop,
            })
        );
        assert_eq!(config.realtime, RealtimeConfig::default());
    }

    fn error_of(text: &str) -> String {
        DriverConfig::parse(text, Path::new("cam.toml"), &with_cell(), None)
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn errors_name_the_file_and_the_key() {
        let error =
            error_of(&FILE_CONFIG.replace("frames_per_second = 100", "frames_per_second = 0"));
        assert!(
            error.contains("cam.toml") && error.contains("file.frames_per_second"),
            "{error}"
        );
        let error = error_of(&FILE_CONFIG.replace("stall_timeout_ms = 50", "stall_timeout_ms = 0"));
        assert!(error.contains("source.stall_timeout_ms"), "{error}");
        let error = error_of(&FILE_CONFIG.replace("[file]", "[realtime]\npriority = 120\n[file]"));
        assert!(error.contains("realtime.priority"), "{error}");
        let error = error_of(&FILE_CONFIG.replace("kind = \"file\"", "kind = \"v4l2\""));
        assert!(error.contains("`v4l2`"), "{error}");
        // Unknown keys and bad values are parse errors that name the key.
        let error = error_of(&FILE_CONFIG.replace("directory", "dir"));
        assert!(
            error.contains("cam.toml") && error.contains("dir"),
            "{error}"
        );
        let error = error_of(&FILE_CONFIG.replace("kind = \"file\"", "kind = \"usb\""));
        assert!(error.contains("kind"), "{error}");
    }

    #[test]
    fn the_shipped_config_is_valid() {
        let path = config_dir().join("camera.toml");
        let config = DriverConfig::load(&path, &Overrides::default(), None).unwrap();
        assert_eq!(config.namespace, vservo_messages::DEFAULT_NAMESPACE);
        // Captured at the cell camera's resolution.
        let SourceConfig::V4l2 { camera, .. } = config.source else {
            panic!("not v4l2");
        };
        assert_eq!([camera.width, camera.height], [640, 480]);
    }

    /// A stand-in for the simulator's source: a scene is valid when the cell is simulated.
    struct Existing;

    impl RenderedSource for Existing {
        fn check_scene(&self, cell: &Cell) -> Result<(), ConfigError> {
            match cell.sim {
                Some(_) => Ok(()),
                None => Err(cell.invalid("sim", "not a simulated cell")),
            }
        }

        fn open(
            &self,
            _: &Cell,
            _: u32,
            _: &vservo_messages::Services<'_>,
            _: Duration,
        ) -> Result<Box<dyn vservo_camera::FrameSource>, crate::SourceError> {
            Err("not in this test".into())
        }
    }

    #[test]
    fn a_sim_source_config_is_checked_by_the_binary_s_rendered_source() {
        let text = "[service]\n[source]\nkind = \"sim\"\n[sim]\n";
        let path = config_dir().join("camera.toml");
        let config = DriverConfig::parse(text, &path, &with_cell(), Some(&Existing)).unwrap();
        assert_eq!(
            config.source,
            SourceConfig::Sim {
                frames_per_second: 100,
            }
        );
        let error_with = |text: &str, overrides: &Overrides| {
            DriverConfig::parse(text, Path::new("cam.toml"), overrides, Some(&Existing))
                .unwrap_err()
                .to_string()
        };
        let real = Overrides {
            cell: Some(config_dir().join("cells/crs-a465.toml")),
            set: Vec::new(),
        };
        let error = error_with(text, &real);
        assert!(
            error.contains("crs-a465.toml") && error.contains("`sim`"),
            "{error}"
        );
        let error = error_with(&format!("{text}frames_per_second = 0\n"), &with_cell());
        assert!(error.contains("sim.frames_per_second"), "{error}");
        let error = error_with("[service]\n[source]\nkind = \"sim\"\n", &with_cell());
        assert!(error.contains("`sim`"), "{error}");
    }

    #[test]
    fn without_a_rendered_source_sim_is_refused_naming_the_binary_that_has_it() {
        let path = config_dir().join("camera-sim.toml");
        let error = DriverConfig::load(&path, &Overrides::default(), None)
            .unwrap_err()
            .to_string();
        assert!(
            error.contains("camera-sim.toml")
                && error.contains("source.kind")
                && error.contains("vservo-sim-camera"),
            "{error}"
        );
    }

    #[test]
    fn v4l2_formats_are_checked() {
        let text = r#"
[service]
[source]
kind = "v4l2"
[v4l2]
device = "/dev/video0"
frames_per_second = 25
formats = ["MJPG"]
"#;
        let error = error_of(text);
        assert!(
            error.contains("v4l2.formats") && error.contains("MJPG"),
            "{error}"
        );
        let config = DriverConfig::parse(
            &text.replace("[\"MJPG\"]", "[\"YUYV\"]"),
            Path::new("c.toml"),
            &with_cell(),
            None,
        )
        .unwrap();
        let SourceConfig::V4l2 { camera, device } = config.source else {
            panic!("not v4l2");
        };
        assert_eq!(device, PathBuf::from("/dev/video0"));
        assert_eq!(camera.formats, vec![PixelFormat::Yuyv]);
        assert_eq!(camera.frame_interval, (1, 25));
    }
}
