//! Small summary statistics shared by the benchmarks and the evaluation tables.
//!
//! One implementation of each, so that every report computes a median or a mean ± std the same way.

use serde::{Deserialize, Serialize};

/// The median of `values` (reordered in place), numpy.median's convention: the mean of the two middle
/// values for an even count. `None` when `values` is empty. Linear time (two selections at most).
pub fn median(values: &mut [f64]) -> Option<f64> {
    let m = values.len();
    if m == 0 {
        return None;
    }
    let mid = m / 2;
    let (lower, &mut upper, _) = values.select_nth_unstable_by(mid, f64::total_cmp);
    if m % 2 == 1 {
        return Some(upper);
    }
    // After the selection every value left of `mid` is <= `upper`: the lower middle is their maximum.
    let lower_mid = lower.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some(f64::midpoint(lower_mid, upper))
}

/// The mean and the population standard deviation (divisor `n`, numpy's default) of `values`;
/// `None` when `values` is empty.
pub fn mean_std(values: &[f64]) -> Option<(f64, f64)> {
    if values.is_empty() {
        return None;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    Some((mean, var.sqrt()))
}

/// Median, minimum and maximum of a set of timings (what the benchmarks report).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// The median ([`median`]'s convention).
    pub median: f64,
    /// The smallest value.
    pub min: f64,
    /// The largest value.
    pub max: f64,
}

impl Summary {
    /// Summarises `values`; every field is NaN when `values` is empty.
    pub fn of(values: &[f64]) -> Self {
        let mut v = values.to_vec();
        Self {
            median: median(&mut v).unwrap_or(f64::NAN),
            min: v.iter().copied().fold(f64::NAN, f64::min),
            max: v.iter().copied().fold(f64::NAN, f64::max),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_uses_numpy_even_convention() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&mut []), None);
    }

    #[test]
    fn mean_std_is_the_population_std() {
        let (mean, std) = mean_std(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(mean, 2.5);
        assert!((std - 1.25_f64.sqrt()).abs() < 1e-15);
        assert_eq!(mean_std(&[]), None);
    }

    #[test]
    fn summary_of_timings() {
        let s = Summary::of(&[0.3, 0.1, 0.2, 0.5]);
        assert_eq!((s.median, s.min, s.max), (0.25, 0.1, 0.5));
        assert!(Summary::of(&[]).median.is_nan());
    }
}
