//! The limits every increment passes before it is published. Each one scales the WHOLE
//! increment vector by one factor, so the joint-space direction (and with it the Cartesian
//! path of the camera) is kept; only when the direction itself must change faster than the
//! acceleration limit allows does the change of the increment get scaled instead.

use vservo_math::robot::{JointLimits, JointVector, MAX_JOINTS};

/// The singularity factor in [0, 1]: 1 below `slowdown`, falling linearly to 0 at `halt`.
pub fn singularity_factor(condition_number: f64, slowdown: f64, halt: f64) -> f64 {
    if !condition_number.is_finite() || condition_number >= halt {
        0.0
    } else if condition_number <= slowdown {
        1.0
    } else {
        (halt - condition_number) / (halt - slowdown)
    }
}

/// The largest increment x that still stops within `distance` when each following increment
/// is at most `delta` (= a·T²) smaller: x + (x − δ) + … + (x − (n−1)δ) ≤ distance with all n
/// terms positive, the exact discrete braking curve (≈ √(2·a·d)·T).
pub fn braking_increment(distance: f64, delta: f64) -> f64 {
    if distance <= 0.0 {
        return 0.0;
    }
    // Smallest n with δ·n(n+1)/2 ≥ d, then x = (d + δ·n(n−1)/2)/n ∈ ((n−1)δ, nδ].
    let mut n = ((-1.0 + (1.0 + 8.0 * distance / delta).sqrt()) / 2.0)
        .ceil()
        .max(1.0);
    while n > 1.0 && delta * (n - 1.0) * n / 2.0 >= distance {
        n -= 1.0;
    }
    while delta * n * (n + 1.0) / 2.0 < distance {
        n += 1.0;
    }
    ((distance + delta * n * (n - 1.0) / 2.0) / n).min(distance)
}

/// The largest factor f ≤ 1 so that no joint of `f·dq`, starting at `q`, ends inside the
/// margin of its range `[lower + margin, upper − margin]`, and so that every joint moving
/// towards its margin can still brake to rest before it within `max_acceleration` (the
/// discrete form of speed ≤ √(2·a·d)). A joint already inside the margin may only move out.
pub fn margin_factor(
    q: &JointVector,
    dq: &JointVector,
    limits: &JointLimits,
    margin: f64,
    max_acceleration: &JointVector,
    period_s: f64,
) -> f64 {
    let (lower, upper) = (limits.lower(), limits.upper());
    let mut factor = 1.0_f64;
    for i in 0..limits.dof() {
        let step = dq[i];
        if step == 0.0 {
            continue;
        }
        let distance = if step > 0.0 {
            (upper[i] - margin) - q[i]
        } else {
            q[i] - (lower[i] + margin)
        };
        if distance <= 0.0 {
            return 0.0;
        }
        let allowed = braking_increment(distance, max_acceleration[i] * period_s * period_s);
        if step.abs() > allowed {
            factor = factor.min(allowed / step.abs());
        }
    }
    factor
}

/// The increment nearest to `wanted` that respects the acceleration limit relative to
/// `previous` (|Δq_i − previous_i| ≤ a_i·T²). First choice: `f·wanted` with the largest
/// f ∈ [0, 1] (direction kept). If no such f exists (the direction must turn), the change
/// `wanted − previous` is scaled by one factor instead. Returns the increment and whether it
/// was limited.
pub fn limit_acceleration(
    previous: &JointVector,
    wanted: &JointVector,
    max_acceleration: &JointVector,
    period_s: f64,
    dof: usize,
) -> (JointVector, bool) {
    let dof = dof.min(MAX_JOINTS);
    let t2 = period_s * period_s;
    // The f for which every |f·w_i − p_i| ≤ a_i T² form an interval [low, high].
    let mut low = 0.0_f64;
    let mut high = 1.0_f64;
    for i in 0..dof {
        let bound = max_acceleration[i] * t2;
        let (p, w) = (previous[i], wanted[i]);
        if w == 0.0 {
            if p.abs() > bound {
                low = f64::INFINITY;
            }
            continue;
        }
        let a = (p - bound) / w;
        let b = (p + bound) / w;
        low = low.max(a.min(b));
        high = high.min(a.max(b));
    }
    if low <= high {
        if high >= 1.0 {
            return (*wanted, false);
        }
        return (wanted * high, true);
    }
    let change = wanted - previous;
    let mut factor = 1.0_f64;
    for i in 0..dof {
        let bound = max_acceleration[i] * t2;
        if change[i].abs() > bound {
            factor = factor.min(bound / change[i].abs());
        }
    }
    (previous + change * factor, true)
}

/// One period of a controlled stop: `previous` shrunk towards zero by one common factor so
/// that no joint decelerates faster than its limit. Zero when the rest fits in one period.
pub fn decelerate(
    previous: &JointVector,
    max_acceleration: &JointVector,
    period_s: f64,
    dof: usize,
) -> JointVector {
    let t2 = period_s * period_s;
    let mut shrink = 1.0_f64;
    for i in 0..dof.min(MAX_JOINTS) {
        let p = previous[i].abs();
        if p > 0.0 {
            shrink = shrink.min(max_acceleration[i] * t2 / p);
        }
    }
    if shrink >= 1.0 {
        JointVector::zeros()
    } else {
        previous * (1.0 - shrink)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vservo_math::robot::JointLimit;

    fn v(values: &[f64]) -> JointVector {
        let mut out = JointVector::zeros();
        out.as_mut_slice()[..values.len()].copy_from_slice(values);
        out
    }

    #[test]
    fn singularity_factor_is_linear_between_the_thresholds() {
        assert_eq!(singularity_factor(10.0, 20.0, 40.0), 1.0);
        assert_eq!(singularity_factor(30.0, 20.0, 40.0), 0.5);
        assert_eq!(singularity_factor(40.0, 20.0, 40.0), 0.0);
        assert_eq!(singularity_factor(f64::INFINITY, 20.0, 40.0), 0.0);
    }

    #[test]
    fn acceleration_limit_keeps_the_direction_when_it_can() {
        let a = v(&[1.0, 1.0]);
        let (dq, limited) = limit_acceleration(&v(&[0.0, 0.0]), &v(&[0.01, -0.005]), &a, 0.01, 2);
        assert!(limited);
        // a·T² = 1e-4: the larger joint sets the factor, the ratio stays −2.
        assert!((dq[0] - 1e-4).abs() < 1e-15 && (dq[1] + 0.5e-4).abs() < 1e-15);
        // Reversing: no f keeps the direction, the change is scaled instead.
        let (dq, _) = limit_acceleration(&v(&[1e-3, 0.0]), &v(&[-1e-3, 0.0]), &a, 0.01, 2);
        assert!((dq[0] - 0.9e-3).abs() < 1e-15);
    }

    #[test]
    fn deceleration_reaches_zero_within_the_limit() {
        let a = v(&[2.0, 1.0]);
        let mut dq = v(&[2e-3, -1e-3]);
        let mut steps = 0;
        while dq.amax() > 0.0 {
            let next = decelerate(&dq, &a, 0.01, 2);
            for i in 0..2 {
                assert!((next[i] - dq[i]).abs() <= a[i] * 1e-4 + 1e-15);
                assert!(next[i] * dq[i] >= 0.0, "no reversal");
            }
            dq = next;
            steps += 1;
            assert!(steps < 100);
        }
        assert_eq!(steps, 10);
    }

    #[test]
    fn braking_increments_stop_exactly_within_the_distance() {
        for distance in [1e-5, 0.003, 0.0371, 0.5] {
            let delta = 6e-4;
            let (mut left, mut previous) = (distance, braking_increment(distance, delta));
            left -= previous;
            while left > 1e-15 {
                let x = braking_increment(left, delta);
                assert!(x >= previous - delta - 1e-15 && x <= previous + 1e-15);
                left -= x;
                previous = x;
            }
            assert!(left > -1e-15 && previous <= delta + 1e-15, "{distance}");
        }
    }

    #[test]
    fn margin_factor_stops_before_the_margin() {
        let limits = JointLimits::new(&[JointLimit {
            lower: -1.0,
            upper: 1.0,
            max_velocity: 1.0,
        }])
        .unwrap();
        let a = v(&[100.0]);
        // 0.05 rad to go before the margin at 0.9, δ = a·T² = 0.01: x + (x − δ) + … = 0.05
        // with n = 3 terms: x = (0.05 + 0.03)/3.
        let f = margin_factor(&v(&[0.85]), &v(&[0.1]), &limits, 0.1, &a, 0.01);
        assert!((f * 0.1 - 0.08 / 3.0).abs() < 1e-12, "{f}");
        // Close to the margin the distance itself is the bound.
        let f = margin_factor(&v(&[0.8999]), &v(&[0.1]), &limits, 0.1, &a, 0.01);
        assert!((f * 0.1 - 1e-4).abs() < 1e-12, "{f}");
        // Moving away from the margin is free; into it from inside is refused.
        assert_eq!(
            margin_factor(&v(&[0.95]), &v(&[-0.1]), &limits, 0.1, &a, 0.01),
            1.0
        );
        assert_eq!(
            margin_factor(&v(&[0.95]), &v(&[0.01]), &limits, 0.1, &a, 0.01),
            0.0
        );
    }
}
