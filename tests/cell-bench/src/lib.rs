//! The cell benchmark: brings up the simulated cell from the release
//! binaries through the launcher, servos it (PBVS, retargeting back and forth so the arm keeps
//! moving), and records from the messages' own stamps, per frame, the latency from capture to
//! the end of each stage, the cycles lost on the way, and the CPU use of every process.
//!
//! The library holds the parts with logic of their own, each tested on synthetic data:
//! [`stats`] (percentiles), [`record`] (matching the streams per frame and counting what was
//! lost), [`cpu`] (`/proc/<pid>/stat`), [`cell_config`] (the overrides of the shipped configuration:
//! a private bus and optional SCHED_FIFO priorities) and [`report`] (the tables). The bench
//! target `benches/cell.rs` runs them against the live cell.

pub mod cell_config;
pub mod cpu;
pub mod record;
pub mod report;
pub mod stats;
