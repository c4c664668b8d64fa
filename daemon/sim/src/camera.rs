//! The `sim` frame source: the rendered eye-in-hand camera of the simulated cell, a
//! `FrameSource` ([`SimSource`]) and, as [`RenderedCamera`], the camera process's `sim`
//! source: `vservo-sim-camera` is the camera process (`vservo_camera_driver`) with it plugged
//! in, so the production `vservo-camera` links nothing of the simulator.
//!
//! It subscribes to `SIM_TRUTH` (the object's pose in the camera, published by the cell once
//! per cell period, the state held until the next) and exposes on its own absolute-deadline
//! timer (`clock_nanosleep(TIMER_ABSTIME)` on CLOCK_MONOTONIC, so the rate does not drift with
//! the render time). A frame shows the scene at its tick: the newest truth, as the cell holds
//! it. The frame is stamped with CLOCK_MONOTONIC at the tick (its exposure) and rendered
//! straight into the frame buffer — the shared-memory sample when published.
//!
//! Rendering ahead: the truth a tick will show is known before the tick — the newest truth
//! whose state still holds at the tick (no later cell period begins before it). Such a truth
//! is rendered as soon as it arrives, and the frame goes out at the tick with nothing left to
//! do; a truth that comes later than that (a late or irregular cell) is rendered at the tick
//! instead. Either way the frame shows what the scene is at its tick. To leave the renderer
//! that time, the tick is triggered in step with the cell's clock, half a cell period after a
//! cell period begins (as a cell's camera trigger is taken from the robot controller's
//! clock); the phase is set once, from the first two truths, by delaying one tick.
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
use vservo_camera_driver::{RenderedSource, SourceError};
use vservo_messages::{
    Inlet, MessageError, Services, SimTruth, drain, monotonic_now_ns, wait_for_notification,
};

use crate::render::Renderer;
use crate::scene::Scene;
use vservo_config::{Cell, ConfigFileError};

/// Why the `sim` source could not start.
#[derive(Debug, thiserror::Error)]
pub enum SimSourceError {
    #[error("the scene of the sim source")]
    Scene(#[source] ConfigFileError),
    #[error("cannot build the renderer for the scene")]
    Render(#[from] crate::render::RenderError),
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

/// How the frames so far were rendered.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct RenderCounts {
    /// Before their tick: the truth was known in time.
    pub ahead: u64,
    /// At their tick (no truth known in time, or a newer one came after rendering ahead).
    pub at_tick: u64,
}

/// The rendered camera as a [`FrameSource`].
pub struct SimSource {
    renderer: Renderer,
    truth: Inlet<SimTruth, ()>,
    truth_service: String,
    /// The newest truth and when it was received (CLOCK_MONOTONIC, ns).
    newest: Option<(SimTruth, u64)>,
    /// The cell's period (ns), from two truths' times and sequence numbers.
    cell_period_ns: Option<u64>,
    /// Whether the ticks are in step with the cell's clock yet.
    phase_locked: bool,
    renders: RenderCounts,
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
            cell_period_ns: None,
            phase_locked: false,
            renders: RenderCounts::default(),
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

    /// How the frames so far were rendered.
    pub fn render_counts(&self) -> RenderCounts {
        self.renders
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
            let truth = *sample;
            if let Some((previous, _)) = self.newest
                && truth.sequence > previous.sequence
                && truth.time_ns > previous.time_ns
            {
                let periods = truth.sequence - previous.sequence;
                self.cell_period_ns = Some((truth.time_ns - previous.time_ns) / periods);
            }
            self.newest = Some((truth, monotonic_now_ns()));
        }
        self.lock_phase();
        Ok(())
    }

    /// Once the cell's period is known: delays the next tick to half a cell period after the
    /// start of a cell period (never earlier than it was, so no tick is skipped; by less than
    /// a camera period, so it is still the same tick).
    fn lock_phase(&mut self) {
        let (Some(cell_period), Some((truth, _)), false) =
            (self.cell_period_ns, self.newest, self.phase_locked)
        else {
            return;
        };
        self.phase_locked = true;
        let wanted = (truth.time_ns + cell_period / 2) % cell_period;
        let delay = (wanted + cell_period - self.next_tick_ns % cell_period) % cell_period;
        // Less than one of the camera's own periods: the sequence numbers keep counting ticks.
        self.next_tick_ns += delay % self.period_ns;
    }

    /// The newest truth, if it arrived within the stall time-out before `now_ns`.
    fn fresh_truth(&self, now_ns: u64) -> Option<SimTruth> {
        let (truth, received) = self.newest?;
        (now_ns.saturating_sub(received) <= self.stale_after_ns).then_some(truth)
    }

    /// The fresh truth the tick at `tick_ns` shows, if it is already known: the newest one, if
    /// no later cell period begins before the tick.
    fn truth_for_tick(&self, tick_ns: u64, now_ns: u64) -> Option<SimTruth> {
        let truth = self.fresh_truth(now_ns)?;
        let holds = truth.time_ns <= tick_ns && truth.time_ns + self.cell_period_ns? > tick_ns;
        holds.then_some(truth)
    }

    /// Sleeps until a truth arrives or `deadline_ns` (CLOCK_MONOTONIC) passes.
    fn wait_for_truth(&self, deadline_ns: u64) -> Result<(), CameraError> {
        let remaining = Duration::from_nanos(deadline_ns.saturating_sub(monotonic_now_ns()));
        wait_for_notification(&self.truth.listener, remaining)
            .map_err(|error| CameraError::Capture(std::io::Error::other(error)))
    }

    /// Skips the ticks already missed (the process was late by more than a period),
    /// advancing the sequence past them; returns the next tick.
    fn skip_missed_ticks(&mut self) -> u64 {
        let now = monotonic_now_ns();
        if now >= self.next_tick_ns + self.period_ns {
            let missed = (now - self.next_tick_ns) / self.period_ns;
            self.next_tick_ns += missed * self.period_ns;
            self.sequence = self.sequence.wrapping_add(missed as u32);
        }
        self.next_tick_ns
    }

    /// Waits for the next tick with a fresh-enough truth and renders it into `frame` — ahead
    /// of the tick when the truth is known in time; after `timeout` without one, a stall.
    fn render_next(
        &mut self,
        timeout: Duration,
        frame: &mut [u8],
    ) -> Result<FrameInfo, CameraError> {
        let give_up = monotonic_now_ns().saturating_add(timeout.as_nanos() as u64);
        loop {
            let mut tick = self.skip_missed_ticks();
            // The truth sequence already rendered into `frame` for this tick.
            let mut rendered = None;
            let now = loop {
                self.receive_truth()?;
                // The phase lock may have moved the tick (later, once).
                tick = tick.max(self.next_tick_ns);
                let now = monotonic_now_ns();
                if rendered.is_none()
                    && let Some(truth) = self.truth_for_tick(tick, now)
                {
                    self.render(&truth, frame)?;
                    rendered = Some(truth.sequence);
                }
                if now >= tick {
                    break now;
                }
                if rendered.is_some() {
                    sleep_until(tick);
                } else {
                    self.wait_for_truth(tick)?;
                }
            };
            self.next_tick_ns = tick + self.period_ns;
            // The tick (`now`, its exposure): the newest truth is the scene it shows.
            if let Some(truth) = self.fresh_truth(now) {
                if rendered == Some(truth.sequence) {
                    self.renders.ahead += 1;
                } else {
                    self.render(&truth, frame)?;
                    self.renders.at_tick += 1;
                }
                let info = FrameInfo {
                    width: self.width,
                    height: self.height,
                    stride: self.width,
                    sequence: self.sequence,
                    timestamp: Duration::from_nanos(now),
                };
                self.sequence = self.sequence.wrapping_add(1);
                return Ok(info);
            }
            if now >= give_up {
                return Err(CameraError::Timeout(timeout));
            }
        }
    }

    fn render(&mut self, truth: &SimTruth, frame: &mut [u8]) -> Result<(), CameraError> {
        self.renderer
            .render(&object_in_camera(truth), &[], frame, self.width as usize)
            .map(|_| ())
            .map_err(|error| CameraError::Capture(std::io::Error::other(error)))
    }
}

/// Sleeps until `deadline_ns` (CLOCK_MONOTONIC, absolute); a signal (EINTR) sleeps again to
/// the same deadline — the publish loop checks for shutdown after every frame.
fn sleep_until(deadline_ns: u64) {
    let deadline = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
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

/// [`SimSource`] as the camera process's `sim` source (`[source] kind = "sim"`): the cell's
/// scene is checked when the configuration is loaded, and built when the source opens.
#[derive(Debug, Clone, Copy, Default)]
pub struct RenderedCamera;

impl RenderedSource for RenderedCamera {
    fn check_scene(&self, cell: &Cell) -> Result<(), ConfigFileError> {
        if cell.sim.is_none() {
            return Err(cell.invalid(
                "sim",
                "a rendered camera needs a simulated cell (one with a [sim] table)",
            ));
        }
        Scene::of_cell(cell).map(|_| ())
    }

    fn open(
        &self,
        cell: &Cell,
        frames_per_second: u32,
        services: &Services<'_>,
        stall_timeout: Duration,
    ) -> Result<Box<dyn FrameSource>, SourceError> {
        let scene = Scene::of_cell(cell).map_err(SimSourceError::Scene)?;
        Ok(Box::new(SimSource::open(
            services,
            &scene,
            frames_per_second,
            stall_timeout,
        )?))
    }
}
