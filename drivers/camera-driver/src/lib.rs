//! The camera-driver process as a library: configuration, real-time options and the
//! capture-and-publish loop, so that the thin `vservo-camera` binary, the launcher and tests
//! share one implementation. Kept apart from `vservo-camera` (the frame sources) so that the
//! sources stay free of iceoryx2 and signal handling: the simulator and the tracker use them
//! directly, and the rendered (`sim`) source only has to implement `FrameSource` to be
//! published by [`publish_frames`].

pub mod config;
pub mod driver;

pub use config::{ConfigError, DriverConfig, SourceConfig};
pub use driver::{DriverError, DriverStats, PublishSettings, open_source, publish_frames, run};
