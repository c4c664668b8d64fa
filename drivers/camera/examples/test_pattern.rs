//! A frame source of one's own: a moving grey ramp behind the `FrameSource` trait, read the
//! way the camera process reads any source (`next_frame_into` writes straight into a buffer,
//! in the process a shared-memory sample). A V4L2 device (`V4l2Camera`) or a recorded
//! sequence (`FileSource`) plugs in the same way.
//!
//!   cargo run -p vservo-camera --example test_pattern

use std::mem::MaybeUninit;
use std::time::Duration;

use vservo_camera::{CameraError, Frame, FrameFormat, FrameSource, PixelFormat};

/// A 64×48 ramp that shifts one grey level per frame.
struct Ramp {
    luma: Vec<u8>,
    sequence: u32,
}

impl FrameSource for Ramp {
    fn format(&self) -> FrameFormat {
        FrameFormat {
            width: 64,
            height: 48,
            stride: 64,
            pixel_format: PixelFormat::Grey,
            frame_interval: (1, 100),
        }
    }

    fn next_frame(&mut self, _timeout: Duration) -> Result<Frame<'_>, CameraError> {
        self.sequence += 1;
        for (i, pixel) in self.luma.iter_mut().enumerate() {
            *pixel = ((i % 64) as u32 * 4 + self.sequence) as u8;
        }
        Ok(Frame {
            luma: &self.luma,
            width: 64,
            height: 48,
            stride: 64,
            sequence: self.sequence,
            timestamp: Duration::from_millis(10 * u64::from(self.sequence)),
        })
    }
}

fn main() -> Result<(), CameraError> {
    let mut source = Ramp {
        luma: vec![0; 64 * 48],
        sequence: 0,
    };
    let mut buffer = vec![MaybeUninit::uninit(); 64 * 48];
    for _ in 0..3 {
        let (info, luma) = source.next_frame_into(Duration::from_millis(100), &mut buffer)?;
        println!(
            "frame {} at {:?}: first pixels {:?}",
            info.sequence,
            info.timestamp,
            &luma[..4]
        );
    }
    Ok(())
}
