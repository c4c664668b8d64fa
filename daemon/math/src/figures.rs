//! Figures of a recorded run, computed on its samples: when it settled and how far the camera
//! retreated. One definition of each for every caller — the single-process simulator
//! (`vservo sim`), the demo on the simulated cell and the closed-loop tests — each bringing
//! its own samples, clock and tolerance.

/// Where a run settled: the first sample of the final stretch in which every sample is
/// within the tolerance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Settled {
    /// Index of that sample.
    pub index: usize,
    /// Its time (on the caller's clock): the **settle time**.
    pub time: f64,
    /// From it to the last sample: how long the run has stayed within the tolerance.
    pub held: f64,
}

/// **Settle time**: when the error last entered the tolerance and stayed there up to the last
/// sample — the time of the first sample after the last one outside (`within` false); the
/// first sample's when every sample is within; `None` when the last sample is outside or
/// there is none. `time` gives a sample's time (s, or any unit: `held` is in the same).
///
/// A run that enters the tolerance, leaves and enters again settled at the second entry.
pub fn settled<T>(
    samples: &[T],
    time: impl Fn(&T) -> f64,
    mut within: impl FnMut(&T) -> bool,
) -> Option<Settled> {
    let last = samples.last()?;
    let index = match samples.iter().rposition(|s| !within(s)) {
        None => 0,
        Some(outside) if outside + 1 < samples.len() => outside + 1,
        Some(_) => return None,
    };
    let at = time(&samples[index]);
    Some(Settled {
        index,
        time: at,
        held: time(last) - at,
    })
}

/// **Camera retreat** (cm, ≥ 0): how far the object's depth in the camera (Z of the object
/// origin, the camera backing away along its optical axis) went beyond both the start and the
/// goal depth: the largest of `depths` minus the larger of `start_depth` and `goal_depth`, 0
/// when it never went beyond them (an approach from further away is no retreat, nor is the
/// way to a deeper goal). NaN depths are skipped.
pub fn retreat(depths: impl IntoIterator<Item = f64>, start_depth: f64, goal_depth: f64) -> f64 {
    let deepest = depths.into_iter().fold(f64::NEG_INFINITY, f64::max);
    (deepest - start_depth.max(goal_depth)).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// (t, error) samples; within is error ≤ 1.
    fn run(errors: &[f64]) -> Vec<(f64, f64)> {
        errors
            .iter()
            .enumerate()
            .map(|(k, e)| (k as f64 * 0.1, *e))
            .collect()
    }

    fn settle(samples: &[(f64, f64)]) -> Option<Settled> {
        settled(samples, |s| s.0, |s| s.1 <= 1.0)
    }

    #[test]
    fn settle_time_is_when_the_error_last_entered_the_tolerance_and_stayed() {
        // In at 0.1, out at 0.2, in again from 0.3 to the end.
        let samples = run(&[5.0, 0.5, 2.0, 0.5, 0.0]);
        let s = settle(&samples).unwrap();
        assert_eq!(s.index, 3);
        assert!((s.time - 0.3).abs() < 1e-12);
        assert!((s.held - 0.1).abs() < 1e-12);
    }

    #[test]
    fn a_run_that_ends_outside_has_not_settled() {
        assert_eq!(settle(&run(&[5.0, 0.5, 2.0])), None);
        assert_eq!(settle(&[]), None);
    }

    #[test]
    fn a_run_within_throughout_settled_at_its_first_sample() {
        let samples: Vec<_> = run(&[0.5, 0.2, 0.1])
            .into_iter()
            .map(|(t, e)| (t + 2.0, e))
            .collect();
        let s = settle(&samples).unwrap();
        assert_eq!(s.index, 0);
        assert!((s.time - 2.0).abs() < 1e-12);
        assert!((s.held - 0.2).abs() < 1e-12);
        // A single sample within: settled, held for no time.
        assert_eq!(
            settle(&samples[..1]),
            Some(Settled {
                index: 0,
                time: 2.0,
                held: 0.0
            })
        );
    }

    #[test]
    fn a_nan_error_is_outside() {
        let samples = run(&[0.5, f64::NAN, 0.5]);
        assert_eq!(settle(&samples).unwrap().index, 2);
    }

    #[test]
    fn retreat_counts_only_depth_beyond_start_and_goal() {
        // The π/4 rotation at 35 cm: out to 38.5 cm and back.
        assert!((retreat([35.0, 38.5, 35.0], 35.0, 35.0) - 3.5).abs() < 1e-12);
        // Approaching from 35 to 30 cm: never beyond the start.
        assert_eq!(retreat([35.0, 32.0, 30.0], 35.0, 30.0), 0.0);
        // Backing away to a deeper goal, beyond it by 0.5 cm.
        assert!((retreat([30.0, 35.5, 35.0], 30.0, 35.0) - 0.5).abs() < 1e-12);
        // No samples, or NaN ones: no retreat.
        assert_eq!(retreat([], 30.0, 30.0), 0.0);
        assert!((retreat([f64::NAN, 31.0], 30.0, 30.0) - 1.0).abs() < 1e-12);
    }
}
