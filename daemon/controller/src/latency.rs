//! Latency over a sliding window of the last [`WINDOW`] samples, in fixed storage: recording
//! is O(1) and allocation-free; the percentiles are computed on a `status` request.

use vservo_messages::LatencyStatistics;

/// Samples per window: 10 s at 100 Hz.
pub const WINDOW: usize = 1024;

/// A ring of the newest latency samples (ns).
#[derive(Clone, Debug)]
pub struct LatencyWindow {
    samples: [u64; WINDOW],
    next: usize,
    filled: usize,
    total: u64,
}

impl Default for LatencyWindow {
    fn default() -> Self {
        Self {
            samples: [0; WINDOW],
            next: 0,
            filled: 0,
            total: 0,
        }
    }
}

impl LatencyWindow {
    pub fn record(&mut self, latency_ns: u64) {
        self.samples[self.next] = latency_ns;
        self.next = (self.next + 1) % WINDOW;
        self.filled = (self.filled + 1).min(WINDOW);
        self.total += 1;
    }

    /// p50/p99/max over the window; `samples` counts every sample ever recorded.
    pub fn statistics(&self, scratch: &mut [u64; WINDOW]) -> LatencyStatistics {
        let n = self.filled;
        if n == 0 {
            return LatencyStatistics::default();
        }
        let sorted = &mut scratch[..n];
        sorted.copy_from_slice(&self.samples[..n]);
        sorted.sort_unstable();
        let rank = |p: f64| sorted[((p * n as f64).ceil() as usize).clamp(1, n) - 1];
        LatencyStatistics {
            samples: self.total,
            p50_ns: rank(0.50),
            p99_ns: rank(0.99),
            max_ns: sorted[n - 1],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_window() {
        let mut w = LatencyWindow::default();
        let mut scratch = [0; WINDOW];
        assert_eq!(w.statistics(&mut scratch), LatencyStatistics::default());
        for v in 1..=100 {
            w.record(v);
        }
        let s = w.statistics(&mut scratch);
        assert_eq!(
            (s.samples, s.p50_ns, s.p99_ns, s.max_ns),
            (100, 50, 99, 100)
        );
        for _ in 0..WINDOW {
            w.record(7);
        }
        let s = w.statistics(&mut scratch);
        assert_eq!((s.p50_ns, s.max_ns, s.samples), (7, 7, 100 + WINDOW as u64));
    }
}
