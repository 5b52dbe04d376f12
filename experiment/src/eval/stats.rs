//! The statistics of a measurement: a proportion's Wilson interval, a sample's mean, median and
//! 90th percentile.

use serde::Serialize;

/// The Wilson score interval of `successes` in `n` trials at 95 % (z = 1.96; Wilson 1927):
/// (p̂ + z²/2n ± z·√(p̂(1 − p̂)/n + z²/4n²)) / (1 + z²/n). Unlike p̂ ± z·√(p̂(1 − p̂)/n) it
/// stays inside [0, 1] and is not empty at 0 or n successes.
pub fn wilson95(successes: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let (z, n_f) = (1.959_963_984_540_054_f64, n as f64);
    let p = successes as f64 / n_f;
    let z2 = z * z;
    let centre = p + z2 / (2.0 * n_f);
    let half = z * (p * (1.0 - p) / n_f + z2 / (4.0 * n_f * n_f)).sqrt();
    let d = 1.0 + z2 / n_f;
    [
        ((centre - half) / d).max(0.0),
        ((centre + half) / d).min(1.0),
    ]
}

/// Mean, median and 90th percentile of a sample (the nearest-rank percentile), s.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Spread {
    pub n: usize,
    pub mean: f64,
    pub median: f64,
    pub p90: f64,
}

impl Spread {
    /// `None` for an empty sample.
    pub fn of(values: &[f64]) -> Option<Self> {
        if values.is_empty() {
            return None;
        }
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let rank = |q: f64| v[((q * n as f64).ceil() as usize).clamp(1, n) - 1];
        let median = if n % 2 == 1 {
            v[n / 2]
        } else {
            (v[n / 2 - 1] + v[n / 2]) / 2.0
        };
        Some(Self {
            n,
            mean: v.iter().sum::<f64>() / n as f64,
            median,
            p90: rank(0.9),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_wilson_interval_matches_its_textbook_values() {
        // 95 of 100: [0.8883, 0.9785]; 100 of 100: [0.9630, 1]; 0 of 10: [0, 0.2775].
        let close =
            |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).abs() < 5e-4 && (a[1] - b[1]).abs() < 5e-4;
        assert!(
            close(wilson95(95, 100), [0.8883, 0.9785]),
            "{:?}",
            wilson95(95, 100)
        );
        assert!(
            close(wilson95(100, 100), [0.9630, 1.0]),
            "{:?}",
            wilson95(100, 100)
        );
        assert!(
            close(wilson95(0, 10), [0.0, 0.2775]),
            "{:?}",
            wilson95(0, 10)
        );
        assert_eq!(wilson95(0, 0), [0.0, 1.0]);
    }

    #[test]
    fn mean_median_and_p90_of_a_sample() {
        let s = Spread::of(&[4.0, 1.0, 3.0, 2.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0]).unwrap();
        assert_eq!((s.n, s.mean, s.median, s.p90), (10, 5.5, 5.5, 9.0));
        let s = Spread::of(&[2.0, 1.0, 3.0]).unwrap();
        assert_eq!((s.median, s.p90), (2.0, 3.0));
        assert_eq!(Spread::of(&[]), None);
    }
}
