//! The camera process's configuration file (docs/camera.md), checked on load: every error
//! names the file and the key.

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;
use vservo_camera::{AtEnd, CameraConfig, FileSourceConfig, PixelFormat, ReplayRate};
use vservo_runtime::RealtimeConfig;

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

#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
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
    width: u32,
    height: u32,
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
    /// The scene file (read by the rendered source: camera model, holes, render settings).
    scene: PathBuf,
    #[serde(default = "default_sim_rate")]
    frames_per_second: u32,
}

fn default_sim_rate() -> u32 {
    100
}

/// Which frame source, with its settings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SourceConfig {
    V4l2 {
        device: PathBuf,
        camera: CameraConfig,
    },
    File(FileSourceConfig),
    /// Rendered frames of the simulated cell (checked on load by the binary's
    /// [`RenderedSource`]; read again on open).
    Sim {
        scene: PathBuf,
        frames_per_second: u32,
    },
}

/// The checked configuration of the camera process.
#[derive(Debug, Clone, PartialEq, Eq)]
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
}

/// Why a binary without a rendered source refuses `kind = "sim"`.
const NO_RENDERED_SOURCE: &str = "\"sim\" (frames rendered from the simulated cell's truth) is the source of `vservo-sim-camera`, the simulated cell's camera; this binary has the \"v4l2\" and \"file\" sources";

impl DriverConfig {
    /// Reads and checks `path`; relative paths inside it are relative to its directory.
    /// `rendered`: the binary's `sim` source, which checks the `[sim]` scene; without one,
    /// `kind = "sim"` is an error naming `source.kind`.
    pub fn load(
        path: impl AsRef<Path>,
        rendered: Option<&dyn RenderedSource>,
    ) -> Result<Self, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path, rendered)
    }

    /// Parses `text` as if read from `path` (see [`DriverConfig::load`]).
    pub fn parse(
        text: &str,
        path: &Path,
        rendered: Option<&dyn RenderedSource>,
    ) -> Result<Self, ConfigError> {
        let raw: RawFile = vservo_runtime::config_file::parse_toml(text, path)?;
        let invalid = |key: &str, problem: String| ConfigError::invalid(path, key, problem);
        let base = path.parent().unwrap_or(Path::new("."));

        if let Some(problem) =
            vservo_runtime::config_file::namespace_problem(&raw.service.namespace)
        {
            return Err(invalid("service.namespace", problem));
        }
        if raw.service.node_name.is_empty() {
            return Err(invalid("service.node_name", "must not be empty".into()));
        }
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
                if v4l2.width == 0 || v4l2.height == 0 {
                    return Err(invalid(
                        "v4l2.width",
                        "width and height must be positive".into(),
                    ));
                }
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
                        width: v4l2.width,
                        height: v4l2.height,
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
                let scene = base.join(sim.scene);
                rendered
                    .check_scene(&scene)
                    .map_err(|problem| invalid("sim.scene", problem))?;
                SourceConfig::Sim {
                    scene,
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
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let config =
            DriverConfig::parse(FILE_CONFIG, Path::new("/etc/vservo/camera.toml"), None).unwrap();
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
        DriverConfig::parse(text, Path::new("cam.toml"), None)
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
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/camera.toml");
        let config = DriverConfig::load(&path, None).unwrap();
        assert_eq!(config.namespace, vservo_messages::DEFAULT_NAMESPACE);
        assert!(matches!(config.source, SourceConfig::V4l2 { .. }));
    }

    /// A stand-in for the simulator's source: a scene is valid when its file exists.
    struct Existing;

    impl RenderedSource for Existing {
        fn check_scene(&self, scene: &Path) -> Result<(), String> {
            if scene.is_file() {
                Ok(())
            } else {
                Err(format!("cannot read {}", scene.display()))
            }
        }

        fn open(
            &self,
            _: &Path,
            _: u32,
            _: &vservo_messages::Services<'_>,
            _: Duration,
        ) -> Result<Box<dyn vservo_camera::FrameSource>, crate::SourceError> {
            Err("not in this test".into())
        }
    }

    #[test]
    fn a_sim_source_config_is_checked_by_the_binary_s_rendered_source() {
        let config_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config");
        let text = "[service]\n[source]\nkind = \"sim\"\n[sim]\nscene = \"sim-scene.toml\"\n";
        let path = config_dir.join("camera.toml");
        let config = DriverConfig::parse(text, &path, Some(&Existing)).unwrap();
        assert_eq!(
            config.source,
            SourceConfig::Sim {
                scene: config_dir.join("sim-scene.toml"),
                frames_per_second: 100,
            }
        );
        let error_with = |text: &str| {
            DriverConfig::parse(text, Path::new("cam.toml"), Some(&Existing))
                .unwrap_err()
                .to_string()
        };
        let error = error_with(&text.replace("sim-scene.toml", "missing-scene.toml"));
        assert!(
            error.contains("sim.scene") && error.contains("missing-scene.toml"),
            "{error}"
        );
        let error = error_with(&format!("{text}frames_per_second = 0\n"));
        assert!(error.contains("sim.frames_per_second"), "{error}");
        let error = error_with("[service]\n[source]\nkind = \"sim\"\n");
        assert!(error.contains("`sim`"), "{error}");
    }

    #[test]
    fn without_a_rendered_source_sim_is_refused_naming_the_binary_that_has_it() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/camera-sim.toml");
        let error = DriverConfig::load(&path, None).unwrap_err().to_string();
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
width = 640
height = 480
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
