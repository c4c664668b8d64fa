//! Latency distributions: p50/p99/max by nearest rank over every sample of the run (no
//! sliding window, no interpolation: the p99 of 6 000 cycles is the 5 940th smallest) —
//! the definition of `vservo_messages::latency`, which the `status` table uses too.

use vservo_messages::latency::nearest_rank;

/// The distribution of one latency, ns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Distribution {
    pub samples: usize,
    pub p50_ns: u64,
    pub p99_ns: u64,
    pub max_ns: u64,
}

impl Distribution {
    /// Sorts `samples` in place and takes the nearest-rank percentiles; empty gives zeros.
    pub fn of(samples: &mut [u64]) -> Self {
        if samples.is_empty() {
            return Self::default();
        }
        samples.sort_unstable();
        Self {
            samples: samples.len(),
            p50_ns: nearest_rank(samples, 50),
            p99_ns: nearest_rank(samples, 99),
            max_ns: samples[samples.len() - 1],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles_of_one_to_a_hundred() {
        let mut samples: Vec<u64> = (1..=100).rev().collect();
        let d = Distribution::of(&mut samples);
        assert_eq!(
            d,
            Distribution {
                samples: 100,
                p50_ns: 50,
                p99_ns: 99,
                max_ns: 100
            }
        );
    }

    #[test]
    fn one_outlier_in_six_thousand_does_not_move_the_p99_but_is_the_max() {
        let mut samples = vec![500_000u64; 6000];
        samples[1234] = 11_000_000;
        let d = Distribution::of(&mut samples);
        assert_eq!(
            (d.p50_ns, d.p99_ns, d.max_ns),
            (500_000, 500_000, 11_000_000)
        );
    }

    #[test]
    fn a_single_sample_and_no_sample() {
        assert_eq!(Distribution::of(&mut [7]).p99_ns, 7);
        assert_eq!(Distribution::of(&mut []), Distribution::default());
    }
}
