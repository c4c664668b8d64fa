//! The `sim` frame source: the rendered eye-in-hand camera of the simulated cell.
//!
//! It subscribes to `SIM_TRUTH` (the object's pose in the camera, published by the cell) and,
//! on its own absolute-deadline timer (`clock_nanosleep(TIMER_ABSTIME)` on CLOCK_MONOTONIC, so
//! the rate does not drift with the render time), renders the newest truth straight into the
//! frame buffer — the shared-memory sample when published — stamped with CLOCK_MONOTONIC at
//! render time.
//!
//! Truth and stalls: a tick with a truth that arrived within the stall time-out renders it,
//! even if no newer one came (a real camera keeps seeing the scene). No truth yet, or none
//! within the stall time-out (the cell stopped or died), gives no frame; after the caller's
//! time-out that is a reported stall ([`CameraError::Timeout`]), never a frame from stale
//! truth. A tick missed because the process was late (an overrun of more than a period) is
//! skipped, not caught up, and its sequence number is left out, so the driver counts it as a
//! dropped frame.
//!
//! Nothing is allocated per frame: the renderer's tables, the scratch buffer of
//! [`FrameSource::next_frame`] and the subscriber are made at start-up.

use std::mem::MaybeUninit;
use std::time::Duration;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use vservo_camera::{CameraError, Frame, FrameFormat, FrameInfo, FrameSource, PixelFormat};
use vservo_messages::{Inlet, MessageError, Services, SimTruth, drain, monotonic_now_ns};
use vservo_sim::render::Renderer;
use vservo_sim::scene::Scene;

/// Why the `sim` source could not start.
#[derive(Debug, thiserror::Error)]
pub enum SimSourceError {
    #[error("cannot build the renderer for the scene")]
    Render(#[from] vservo_sim::render::RenderError),
    #[error(transparent)]
    Messages(#[from] MessageError),
    #[error("frames_per_second must be at least 1")]
    Rate,
}

/// The pose of a truth message: translation (cm) and unit quaternion `[i, j, k, w]`.
pub fn object_in_camera(truth: &SimTruth) -> Isometry3<f64> {
    let [x, y, z, i, j, k, w] = truth.object_in_camera;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_quaternion(Quaternion::new(w, i, j, k)),
    )
}

/// The rendered camera as a [`FrameSource`].
pub struct SimSource {
    renderer: Renderer,
    truth: Inlet<SimTruth, ()>,
    truth_service: String,
    /// The newest truth and when it was received (CLOCK_MONOTONIC, ns).
    newest: Option<(SimTruth, u64)>,
    stale_after_ns: u64,
    period_ns: u64,
    /// The next tick, CLOCK_MONOTONIC ns.
    next_tick_ns: u64,
    sequence: u32,
    width: u32,
    height: u32,
    frames_per_second: u32,
    /// For [`FrameSource::next_frame`] only; publishing renders into the sample.
    scratch: Vec<u8>,
}

impl SimSource {
    /// Subscribes to the truth of `services`' namespace and builds the renderer of `scene`;
    /// renders at `frames_per_second`; a truth older than `stall_timeout` is not rendered.
    pub fn open(
        services: &Services<'_>,
        scene: &Scene,
        frames_per_second: u32,
        stall_timeout: Duration,
    ) -> Result<Self, SimSourceError> {
        if frames_per_second == 0 {
            return Err(SimSourceError::Rate);
        }
        let renderer = scene.renderer()?;
        let stream = services.sim_truth()?;
        let truth = stream.inlet()?;
        let [width, height] = scene.resolution();
        let period_ns = 1_000_000_000 / u64::from(frames_per_second);
        Ok(Self {
            renderer,
            truth,
            truth_service: stream.name().to_owned(),
            newest: None,
            stale_after_ns: stall_timeout.as_nanos() as u64,
            period_ns,
            next_tick_ns: monotonic_now_ns() + period_ns,
            sequence: 0,
            width,
            height,
            frames_per_second,
            scratch: vec![0; width as usize * height as usize],
        })
    }

    /// Takes every truth that arrived; keeps the newest.
    fn receive_truth(&mut self) -> Result<(), CameraError> {
        let failed = |source: Box<dyn std::error::Error + Send + Sync>| {
            CameraError::Capture(std::io::Error::other(source))
        };
        drain(&[&self.truth.listener]).map_err(|error| failed(Box::new(error)))?;
        while let Some(sample) = self.truth.subscriber.receive().map_err(|source| {
            failed(Box::new(MessageError::receive(&self.truth_service, source)))
        })? {
            self.newest = Some((*sample, monotonic_now_ns()));
        }
        Ok(())
    }

    /// Sleeps until the next tick (absolute deadline); skips ticks already missed, advancing
    /// the sequence past them.
    fn sleep_until_tick(&mut self) {
        let now = monotonic_now_ns();
        if now >= self.next_tick_ns + self.period_ns {
            let missed = (now - self.next_tick_ns) / self.period_ns;
            self.next_tick_ns += missed * self.period_ns;
            self.sequence = self.sequence.wrapping_add(missed as u32);
        }
        let deadline = libc::timespec {
            tv_sec: (self.next_tick_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (self.next_tick_ns % 1_000_000_000) as libc::c_long,
        };
        // EINTR (a signal): sleep again until the same deadline; the publish loop checks for
        // shutdown after every frame, at most one period later.
        // SAFETY: a valid timespec; no remainder is needed with TIMER_ABSTIME.
        while unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &deadline,
                std::ptr::null_mut(),
            )
        } == libc::EINTR
        {}
        self.next_tick_ns += self.period_ns;
    }

    /// Waits for the next tick with a fresh-enough truth and renders it into `frame`; after
    /// `timeout` without one, a stall.
    fn render_next(
        &mut self,
        timeout: Duration,
        frame: &mut [u8],
    ) -> Result<FrameInfo, CameraError> {
        let give_up = monotonic_now_ns().saturating_add(timeout.as_nanos() as u64);
        loop {
            self.sleep_until_tick();
            self.receive_truth()?;
            let now = monotonic_now_ns();
            if let Some((truth, received)) = self.newest
                && now.saturating_sub(received) <= self.stale_after_ns
            {
                let capture_ns = now;
                self.renderer
                    .render(&object_in_camera(&truth), &[], frame, self.width as usize)
                    .map_err(|error| CameraError::Capture(std::io::Error::other(error)))?;
                let info = FrameInfo {
                    width: self.width,
                    height: self.height,
                    stride: self.width,
                    sequence: self.sequence,
                    timestamp: Duration::from_nanos(capture_ns),
                };
                self.sequence = self.sequence.wrapping_add(1);
                return Ok(info);
            }
            if now >= give_up {
                return Err(CameraError::Timeout(timeout));
            }
        }
    }
}

impl FrameSource for SimSource {
    fn format(&self) -> FrameFormat {
        FrameFormat {
            width: self.width,
            height: self.height,
            stride: self.width,
            pixel_format: PixelFormat::Grey,
            frame_interval: (1, self.frames_per_second),
        }
    }

    fn next_frame(&mut self, timeout: Duration) -> Result<Frame<'_>, CameraError> {
        let mut scratch = std::mem::take(&mut self.scratch);
        let rendered = self.render_next(timeout, &mut scratch);
        self.scratch = scratch;
        let info = rendered?;
        Ok(Frame {
            luma: &self.scratch,
            width: info.width,
            height: info.height,
            stride: info.stride,
            sequence: info.sequence,
            timestamp: info.timestamp,
        })
    }

    fn next_frame_into<'d>(
        &mut self,
        timeout: Duration,
        destination: &'d mut [MaybeUninit<u8>],
    ) -> Result<(FrameInfo, &'d mut [u8]), CameraError> {
        let bytes = self.width as usize * self.height as usize;
        if destination.len() < bytes {
            return Err(CameraError::DestinationTooSmall {
                bytes: destination.len(),
                needed: bytes,
            });
        }
        let destination = &mut destination[..bytes];
        // The renderer writes every pixel, but it takes initialised bytes: zero them first
        // (a memset, cheap next to the rendering).
        destination.fill(MaybeUninit::new(0));
        // SAFETY: every element was initialised by the fill above; MaybeUninit<u8> and u8 have
        // the same layout.
        let frame = unsafe { &mut *(destination as *mut [MaybeUninit<u8>] as *mut [u8]) };
        let info = self.render_next(timeout, frame)?;
        Ok((info, frame))
    }
}
