//! The HIL guest's speed, measured once at boot by `guest-suite`: a fixed CPU-bound workload
//! (a 640×480 frame shaded pixel by pixel with floating-point work, like the simulated
//! camera's renderer) run on every CPU at once, and the wall time of the slowest.
//!
//! Every CPU at once, because the guest's cell keeps both vCPUs busy: on a host whose other
//! CPU is taken by another process the guest's vCPUs share what is left, which a probe on
//! one vCPU would not see.
//!
//! Prints one line, `probe_ms=<wall time of the slowest CPU, ms> cpus=<n>`, and exits 0.
//!   hil-speed-probe [--passes N]

use std::hint::black_box;
use std::time::Instant;

/// Passes over the frame per CPU (about 0.03 s per CPU on a current x86 host, natively).
const DEFAULT_PASSES: u32 = 6;
const WIDTH: usize = 640;
const HEIGHT: usize = 480;

/// Shades one frame: per pixel, the distance to a moving disc and a smooth edge, as a
/// renderer does for one hole.
fn shade(frame: &mut [u8], pass: u32) -> u64 {
    let (cx, cy) = (320.0 + f64::from(pass % 17), 240.0 - f64::from(pass % 13));
    let mut sum = 0u64;
    for (v, row) in frame.chunks_exact_mut(WIDTH).enumerate() {
        for (u, pixel) in row.iter_mut().enumerate() {
            let (dx, dy) = (u as f64 - cx, v as f64 - cy);
            let r = (dx * dx + dy * dy).sqrt();
            let edge = 1.0 / (1.0 + (-(r - 60.0) * 0.5).exp());
            *pixel = (40.0 + 180.0 * edge) as u8;
            sum += u64::from(*pixel);
        }
    }
    sum
}

fn main() {
    let mut args = std::env::args().skip(1);
    let mut passes = DEFAULT_PASSES;
    while let Some(arg) = args.next() {
        match (arg.as_str(), args.next().and_then(|n| n.parse().ok())) {
            ("--passes", Some(n)) if n > 0 => passes = n,
            _ => {
                eprintln!("usage: hil-speed-probe [--passes N (> 0)]");
                std::process::exit(2);
            }
        }
    }
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let workers: Vec<_> = (0..cpus)
        .map(|_| {
            std::thread::spawn(move || {
                let mut frame = vec![0u8; WIDTH * HEIGHT];
                let begun = Instant::now();
                let mut sum = 0;
                for pass in 0..passes {
                    sum += shade(black_box(&mut frame), pass);
                }
                black_box(sum);
                begun.elapsed()
            })
        })
        .collect();
    let slowest = workers
        .into_iter()
        .map(|w| w.join().expect("probe thread"))
        .max()
        .unwrap_or_default();
    println!("probe_ms={:.0} cpus={cpus}", slowest.as_secs_f64() * 1e3);
}
