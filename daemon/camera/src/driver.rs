//! The capture-and-publish loop: each frame goes from the source straight into a loaned
//! shared-memory sample (the frame's one copy, or the YUYV→luma conversion), is stamped and
//! sent, and the frame event is notified. Sequence gaps are counted as dropped frames, a
//! deadline without a frame as a stall.

use std::time::{Duration, Instant};

use vservo_camera::{
    AtEnd, CameraError, FileSource, FrameFormat, FrameSource, PixelFormat, ReplayRate, V4l2Camera,
};
use vservo_messages::iceoryx2::prelude::CallbackProgression;
use vservo_messages::{
    Fourcc, FrameHeader, MessageError, Outlet, Services, Shutdown, SourceKind, Stamp,
    monotonic_now_ns, open_node, waitset,
};

use crate::config::{DriverConfig, SourceConfig};
use crate::{RenderedSource, SourceError};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use vservo_runtime::{SupervisionError, Supervisor, apply_realtime};

/// Errors that end the camera process.
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    #[error(transparent)]
    Messages(#[from] MessageError),
    #[error(transparent)]
    Supervision(#[from] SupervisionError),
    #[error("the frame source failed")]
    Camera(#[from] CameraError),
    #[error("cannot loan a {bytes}-byte frame sample on {service:?}")]
    Loan {
        service: String,
        bytes: usize,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error(
        "the source delivered a {width}x{height} (stride {stride}) frame, it negotiated {expected_width}x{expected_height} (stride {expected_stride})"
    )]
    FormatChanged {
        width: u32,
        height: u32,
        stride: u32,
        expected_width: u32,
        expected_height: u32,
        expected_stride: u32,
    },
    #[error("cannot start the sim source")]
    Sim(#[source] SourceError),
    #[error(
        "the sim source is not in this binary: it is `vservo-sim-camera`'s, the simulated cell's camera"
    )]
    NoRenderedSource,
    #[error("the source wrote the frame outside the shared-memory sample")]
    WroteElsewhere,
    #[error("{connected} of {wanted} subscribers connected within {waited:?}")]
    NoSubscribers {
        wanted: usize,
        connected: usize,
        waited: Duration,
    },
}

/// Counters of one run.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct DriverStats {
    pub published: u64,
    /// Frames missing from the source's sequence numbers.
    pub dropped: u64,
    /// Deadlines (`stall_timeout`) that passed without a frame.
    pub stalls: u64,
    /// Whether the run ended on SIGTERM/SIGINT (otherwise: the end of a recorded sequence).
    pub shut_down: bool,
}

impl std::fmt::Display for DriverStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "published {} frames, {} dropped, {} stalls",
            self.published, self.dropped, self.stalls
        )
    }
}

/// Settings of the publish loop that do not depend on the source.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PublishSettings {
    pub source_kind: SourceKind,
    pub source_id: u32,
    pub stall_timeout: Duration,
}

/// What the status line shows: stored by the publish loop (relaxed atomics, no
/// allocation), read by the status thread.
#[derive(Debug, Default)]
pub struct Shown {
    pub published: AtomicU64,
    pub stalls: AtomicU64,
    pub dropped: AtomicU64,
}

impl Shown {
    fn record(&self, stats: &DriverStats) {
        self.published.store(stats.published, Ordering::Relaxed);
        self.stalls.store(stats.stalls, Ordering::Relaxed);
        self.dropped.store(stats.dropped, Ordering::Relaxed);
    }
}

/// Opens the configured source; the `sim` source (the binary's `rendered`, if it has one)
/// subscribes to the truth on `services` and treats a truth older than `stall_timeout` as
/// none. Any [`FrameSource`] can be handed to [`publish_frames`].
pub fn open_source(
    config: &SourceConfig,
    cell: &vservo_config::Cell,
    services: &Services<'_>,
    stall_timeout: Duration,
    rendered: Option<&dyn RenderedSource>,
) -> Result<(Box<dyn FrameSource>, SourceKind), DriverError> {
    Ok(match config {
        SourceConfig::V4l2 { device, camera } => (
            Box::new(V4l2Camera::open(device, camera)?),
            SourceKind::V4l2,
        ),
        SourceConfig::File(file) => (Box::new(FileSource::open(file.clone())?), SourceKind::File),
        SourceConfig::Sim { frames_per_second } => {
            let rendered = rendered.ok_or(DriverError::NoRenderedSource)?;
            (
                rendered
                    .open(cell, *frames_per_second, services, stall_timeout)
                    .map_err(DriverError::Sim)?,
                SourceKind::Sim,
            )
        }
    })
}

fn fourcc(format: PixelFormat) -> Fourcc {
    Fourcc(format.fourcc())
}

/// Extends the source's 32-bit counter to 64 bits across wrap-arounds.
#[derive(Debug, Default)]
struct SequenceExtender {
    last: Option<u64>,
}

impl SequenceExtender {
    /// The extended sequence and the number of frames missing before it.
    fn next(&mut self, raw: u32) -> (u64, u64) {
        let Some(last) = self.last else {
            self.last = Some(u64::from(raw));
            return (u64::from(raw), 0);
        };
        let high = last & !0xFFFF_FFFF;
        let mut extended = high | u64::from(raw);
        if extended <= last {
            extended += 1 << 32;
        }
        self.last = Some(extended);
        (extended, extended - last - 1)
    }
}

/// Captures and publishes until the source ends (a recorded sequence without repeat) or
/// `shutdown` is requested. A stall is reported, counted and waited out, never fatal.
pub fn publish_frames(
    source: &mut dyn FrameSource,
    outlet: &Outlet<[u8], vservo_messages::FrameHeader>,
    settings: &PublishSettings,
    shutdown: &Shutdown,
    supervisor: &Supervisor,
    shown: &Shown,
) -> Result<DriverStats, DriverError> {
    let format: FrameFormat = source.format();
    let frame_bytes = format.stride as usize * format.height as usize;
    let mut stats = DriverStats::default();
    let mut sequences = SequenceExtender::default();
    let mut last_frame_at = Instant::now();
    let mut stalled = false;
    while !shutdown.requested() {
        supervisor.beat();
        shown.record(&stats);
        let mut sample = outlet
            .publisher
            .loan_slice_uninit(frame_bytes)
            .map_err(|source| DriverError::Loan {
                service: outlet.service().to_owned(),
                bytes: frame_bytes,
                source: Box::new(source),
            })?;
        let sample_start = sample.payload().as_ptr() as usize;
        let info = match source.next_frame_into(settings.stall_timeout, sample.payload_mut()) {
            Ok((info, written)) => {
                if written.as_ptr() as usize != sample_start || written.len() != frame_bytes {
                    return Err(DriverError::WroteElsewhere);
                }
                info
            }
            Err(CameraError::Timeout(_)) => {
                stats.stalls += 1;
                if !stalled {
                    tracing::warn!(
                        deadline = ?settings.stall_timeout,
                        after_sequence = ?sequences.last,
                        "camera stall: no frame within the deadline"
                    );
                    stalled = true;
                }
                continue;
            }
            Err(CameraError::EndOfSequence { frames, .. }) => {
                tracing::info!(frames, "recorded sequence ended");
                return Ok(stats);
            }
            Err(error) if shutdown.requested() => {
                // A signal interrupted the capture (EINTR): not a camera failure.
                tracing::debug!(%error, "capture interrupted by shutdown");
                break;
            }
            Err(error) => return Err(error.into()),
        };
        if (info.width, info.height, info.stride) != (format.width, format.height, format.stride) {
            return Err(DriverError::FormatChanged {
                width: info.width,
                height: info.height,
                stride: info.stride,
                expected_width: format.width,
                expected_height: format.height,
                expected_stride: format.stride,
            });
        }
        if stalled {
            tracing::info!(
                stalled_for = ?last_frame_at.elapsed(),
                "camera stall ended: frames resumed"
            );
            stalled = false;
        }
        last_frame_at = Instant::now();
        let (sequence, dropped) = sequences.next(info.sequence);
        if dropped > 0 {
            tracing::warn!(sequence, dropped, "frames dropped (sequence gap)");
        }
        stats.dropped += dropped;
        *sample.user_header_mut() = FrameHeader {
            stamp: Stamp {
                sequence,
                capture_time_ns: info.timestamp.as_nanos() as u64,
            },
            publish_time_ns: monotonic_now_ns(),
            width: info.width,
            height: info.height,
            stride: info.stride,
            pixel_format: fourcc(format.pixel_format),
            source_kind: settings.source_kind.code(),
            source_id: settings.source_id,
            dropped_before: dropped.min(u64::from(u32::MAX)) as u32,
            reserved: 0,
        };
        // SAFETY: `next_frame_into` returned `&mut [u8]` over exactly the sample's
        // `frame_bytes` payload bytes (checked above: same start, same length), and a
        // `&mut [u8]` can only exist over initialised bytes.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|source| MessageError::Send {
            service: outlet.service().to_owned(),
            source: Box::new(source),
        })?;
        outlet.notify()?;
        stats.published += 1;
    }
    stats.shut_down = true;
    Ok(stats)
}

/// Waits, asleep in a WaitSet, until `wanted` subscribers are connected (checked on a 5 ms
/// tick: iceoryx2 sends no event when a subscriber appears), or shutdown.
fn wait_for_subscribers(
    subscribers: impl Fn() -> usize,
    wanted: usize,
    patience: Duration,
    shutdown: &Shutdown,
    supervisor: &Supervisor,
) -> Result<bool, DriverError> {
    if wanted == 0 || subscribers() >= wanted {
        return Ok(true);
    }
    let waitset = waitset()?;
    let _signal = waitset
        .attach_notification(shutdown)
        .map_err(|source| MessageError::Wait(Box::new(source)))?;
    let _tick = waitset
        .attach_interval(Duration::from_millis(5))
        .map_err(|source| MessageError::Wait(Box::new(source)))?;
    let start = Instant::now();
    loop {
        supervisor.beat();
        if shutdown.take() {
            return Ok(false);
        }
        if subscribers() >= wanted {
            return Ok(true);
        }
        if start.elapsed() > patience {
            return Err(DriverError::NoSubscribers {
                wanted,
                connected: subscribers(),
                waited: patience,
            });
        }
        waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, patience)
            .map_err(|source| MessageError::Wait(Box::new(source)))?;
    }
}

/// The whole process: real-time options, node, frame service, source, publish loop;
/// `rendered` is the binary's `sim` source, if it has one.
pub fn run(
    config: &DriverConfig,
    shutdown: &Shutdown,
    rendered: Option<&dyn RenderedSource>,
) -> Result<DriverStats, DriverError> {
    let mut supervisor = Supervisor::start()?;
    supervisor.check_wait(
        "camera config [source] stall_timeout_ms",
        config.stall_timeout,
    )?;
    apply_realtime(&config.realtime);
    let (node, cleaned) = open_node(&config.node_name)?;
    if cleaned > 0 {
        tracing::info!(cleaned, "removed the resources of dead iceoryx2 nodes");
    }
    let services = Services::new(&node, &config.namespace);
    let frames = services.frames()?;
    let (mut source, source_kind) = open_source(
        &config.source,
        &config.cell,
        &services,
        config.stall_timeout,
        rendered,
    )?;
    let format = source.format();
    let (num, den) = format.frame_interval;
    if num > 0 && Duration::from_secs_f64(f64::from(num) / f64::from(den)) >= config.stall_timeout {
        tracing::warn!(
            frame_interval = ?(num, den),
            stall_timeout = ?config.stall_timeout,
            "the stall timeout is not longer than the frame interval: every frame will count as a stall"
        );
    }
    if let SourceConfig::File(file) = &config.source {
        tracing::info!(
            directory = %file.directory.display(),
            rate = ?file.rate,
            repeat = file.at_end == AtEnd::Loop,
            recorded = file.rate == ReplayRate::Recorded,
            "replaying a recorded sequence"
        );
    }
    if let SourceConfig::Sim { frames_per_second } = &config.source {
        tracing::info!(
            cell = %config.cell.path().display(),
            frames_per_second,
            truth = %services.full_name(vservo_messages::names::SIM_TRUTH),
            "rendering the simulated cell's truth"
        );
    }
    tracing::info!(
        service = frames.name(),
        width = format.width,
        height = format.height,
        stride = format.stride,
        pixel_format = ?format.pixel_format,
        "camera open"
    );
    let outlet = frames.slice_outlet(format.stride as usize * format.height as usize)?;
    // Ready: the frame service is open and the source is streaming (before waiting for
    // subscribers, which start after this unit).
    let shown = Arc::new(Shown::default());
    {
        let shown = shown.clone();
        let (width, height) = (format.width, format.height);
        supervisor.ready(
            &format!("streaming {width}x{height} ({source_kind:?} source)"),
            Box::new(move |rate| {
                format!(
                    "streaming {width}x{height}; {rate:.1} frames/s; {} published, {} dropped, {} stalls",
                    shown.published.load(Ordering::Relaxed),
                    shown.dropped.load(Ordering::Relaxed),
                    shown.stalls.load(Ordering::Relaxed)
                )
            }),
        );
    }
    if !wait_for_subscribers(
        || frames.subscribers(),
        config.wait_for_subscribers,
        config.subscriber_patience,
        shutdown,
        &supervisor,
    )? {
        return Ok(DriverStats {
            shut_down: true,
            ..DriverStats::default()
        });
    }
    publish_frames(
        &mut *source,
        &outlet,
        &PublishSettings {
            source_kind,
            source_id: config.source_id,
            stall_timeout: config.stall_timeout,
        },
        shutdown,
        &supervisor,
        &shown,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_gaps_are_counted_and_wraps_extended() {
        let mut extender = SequenceExtender::default();
        assert_eq!(extender.next(5), (5, 0));
        assert_eq!(extender.next(6), (6, 0));
        assert_eq!(extender.next(9), (9, 2));
        let mut extender = SequenceExtender::default();
        assert_eq!(extender.next(u32::MAX - 1), (u64::from(u32::MAX) - 1, 0));
        assert_eq!(extender.next(u32::MAX), (u64::from(u32::MAX), 0));
        assert_eq!(extender.next(1), ((1 << 32) + 1, 1));
    }
}
