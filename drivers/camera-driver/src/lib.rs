//! The camera-driver process as a library: configuration, real-time options and the
//! capture-and-publish loop, so that the thin `vservo-camera` binary, the launcher and tests
//! share one implementation. Kept apart from `vservo-camera` (the frame sources) so that the
//! sources stay free of iceoryx2 and signal handling: the simulator and the tracker use them
//! directly. The rendered (`sim`) source ([`sim_source`]) lives here, not there, because it
//! subscribes to the cell's truth over iceoryx2; it implements `FrameSource`, so
//! [`publish_frames`] publishes it like the others.

pub mod config;
pub mod driver;
pub mod sim_source;

pub use config::{ConfigError, DriverConfig, SourceConfig};
pub use driver::{
    DriverError, DriverStats, PublishSettings, Shown, open_source, publish_frames, run,
};
pub use sim_source::{RenderCounts, SimSource, SimSourceError, object_in_camera};
