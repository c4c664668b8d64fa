//! Latency over a sliding window of the newest samples, reported as [`LatencyStatistics`]:
//! the one definition behind every latency the `status` table shows (the controller's
//! stages, the joint driver's capture → CAN write) and the cell bench's figures.
//!
//! **Percentiles are nearest-rank**: the p-th percentile of n samples is the smallest sample
//! with at least p % of the samples at or below it, i.e. the ⌈p·n/100⌉-th smallest (the
//! smallest one for p·n < 100). It is always a measured sample (no interpolation) and never
//! below p % of the window: the p99 of 1..=100 is 99, of 128 samples the 127th smallest.
//! `max` is the window's largest sample, `samples` counts every sample ever recorded.

use crate::LatencyStatistics;

/// The nearest-rank `percent` percentile of `sorted` (ascending, non-empty): the smallest
/// sample with at least `percent` % of the samples at or below it.
///
/// # Panics
/// If `sorted` is empty.
pub fn nearest_rank(sorted: &[u64], percent: u64) -> u64 {
    let n = sorted.len() as u64;
    let rank = (n * percent.min(100)).div_ceil(100).max(1);
    sorted[(rank - 1) as usize]
}

/// p50, p99 and max of `sorted` (ascending) by [`nearest_rank`]; zeros when empty, with
/// `samples` as given.
pub fn statistics_of_sorted(sorted: &[u64], samples: u64) -> LatencyStatistics {
    match sorted.last() {
        None => LatencyStatistics {
            samples,
            ..LatencyStatistics::default()
        },
        Some(&max_ns) => LatencyStatistics {
            samples,
            p50_ns: nearest_rank(sorted, 50),
            p99_ns: nearest_rank(sorted, 99),
            max_ns,
        },
    }
}

/// A ring of the newest `capacity` latency samples (ns), in storage allocated once at
/// construction: [`record`](Self::record) is O(1) and [`statistics`](Self::statistics)
/// sorts a copy in the window's own scratch space, neither touches the heap.
#[derive(Clone, Debug)]
pub struct LatencyWindow {
    samples: Box<[u64]>,
    scratch: Box<[u64]>,
    next: usize,
    filled: usize,
    total: u64,
}

impl LatencyWindow {
    /// An empty window of the newest `capacity` samples.
    ///
    /// # Panics
    /// If `capacity` is 0.
    pub fn new(capacity: usize) -> Self {
        assert!(capacity > 0, "a latency window holds at least one sample");
        Self {
            samples: vec![0; capacity].into_boxed_slice(),
            scratch: vec![0; capacity].into_boxed_slice(),
            next: 0,
            filled: 0,
            total: 0,
        }
    }

    /// How many samples the window holds at most.
    pub fn capacity(&self) -> usize {
        self.samples.len()
    }

    /// Adds a sample, replacing the oldest once the window is full.
    pub fn record(&mut self, latency_ns: u64) {
        self.samples[self.next] = latency_ns;
        self.next = (self.next + 1) % self.samples.len();
        self.filled = (self.filled + 1).min(self.samples.len());
        self.total += 1;
    }

    /// p50/p99/max over the window (nearest rank, see the module); `samples` counts every
    /// sample ever recorded. All zeros before the first sample.
    pub fn statistics(&mut self) -> LatencyStatistics {
        let sorted = &mut self.scratch[..self.filled];
        sorted.copy_from_slice(&self.samples[..self.filled]);
        sorted.sort_unstable();
        statistics_of_sorted(sorted, self.total)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn triple(s: LatencyStatistics) -> (u64, u64, u64, u64) {
        (s.samples, s.p50_ns, s.p99_ns, s.max_ns)
    }

    #[test]
    fn nearest_rank_is_the_smallest_sample_with_the_share_at_or_below_it() {
        let hundred: Vec<u64> = (1..=100).collect();
        assert_eq!(nearest_rank(&hundred, 50), 50);
        assert_eq!(nearest_rank(&hundred, 99), 99);
        assert_eq!(nearest_rank(&hundred, 100), 100);
        assert_eq!(nearest_rank(&hundred, 0), 1);
        // 128 samples: p50 is the 64th, p99 the 127th (126.72 rounded up).
        let window: Vec<u64> = (1..=128).collect();
        assert_eq!(nearest_rank(&window, 50), 64);
        assert_eq!(nearest_rank(&window, 99), 127);
        // Fewer than 100 samples: p99 is the largest; one sample is every percentile.
        assert_eq!(nearest_rank(&[3, 5, 8], 99), 8);
        assert_eq!(nearest_rank(&[3, 5, 8], 50), 5);
        assert_eq!(nearest_rank(&[7], 1), 7);
    }

    #[test]
    fn one_outlier_in_six_thousand_moves_only_the_max() {
        let mut samples = vec![500_000u64; 6000];
        samples[1234] = 11_000_000;
        samples.sort_unstable();
        assert_eq!(
            triple(statistics_of_sorted(&samples, 6000)),
            (6000, 500_000, 500_000, 11_000_000)
        );
    }

    #[test]
    fn an_empty_window_reports_zeros() {
        let mut window = LatencyWindow::new(8);
        assert_eq!(window.statistics(), LatencyStatistics::default());
    }

    #[test]
    fn percentiles_of_a_partly_filled_window() {
        let mut window = LatencyWindow::new(1024);
        for v in (1..=100).rev() {
            window.record(v);
        }
        assert_eq!(triple(window.statistics()), (100, 50, 99, 100));
    }

    #[test]
    fn a_full_window_holds_the_newest_samples_and_counts_all() {
        let mut window = LatencyWindow::new(128);
        for latency in 1..=200u64 {
            window.record(latency * 1000);
        }
        // The window holds the last 128: 73..=200 µs; the max is the window's.
        assert_eq!(
            triple(window.statistics()),
            (200, 136_000, 199_000, 200_000)
        );
        for _ in 0..128 {
            window.record(7);
        }
        assert_eq!(triple(window.statistics()), (328, 7, 7, 7));
        assert_eq!(window.capacity(), 128);
    }

    #[test]
    fn statistics_leave_the_window_as_it_was() {
        let mut window = LatencyWindow::new(4);
        for v in [40, 10, 30] {
            window.record(v);
        }
        let first = window.statistics();
        window.record(20);
        window.record(50);
        // 10 20 30 50 after the oldest (40) left: p50 is the 2nd, p99 and max the 4th.
        assert_eq!(triple(window.statistics()), (5, 20, 50, 50));
        assert_eq!(triple(first), (3, 30, 40, 40));
    }
}
