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

/// The ranks of `values` from 1, ties given the mean of the ranks they span (the convention of
/// `scipy.stats.rankdata`).
pub fn ranks(values: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
    let mut out = vec![0.0; values.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i + 1;
        while j < order.len() && values[order[j]].total_cmp(&values[order[i]]).is_eq() {
            j += 1;
        }
        // Positions i..j (0-based) share the ranks i + 1 ..= j.
        let rank = (i + j + 1) as f64 / 2.0;
        for &k in &order[i..j] {
            out[k] = rank;
        }
        i = j;
    }
    out
}

/// The Pearson correlation of two equally long samples; `None` when they are shorter than 2, of
/// different lengths, or either is constant.
pub fn pearson(x: &[f64], y: &[f64]) -> Option<f64> {
    if x.len() != y.len() || x.len() < 2 {
        return None;
    }
    let (mx, _) = mean_std(x)?;
    let (my, _) = mean_std(y)?;
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    (sxx > 0.0 && syy > 0.0).then(|| sxy / (sxx * syy).sqrt())
}

/// The Spearman rank correlation: [`pearson`] of the [`ranks`] (ties averaged, as scipy's
/// `spearmanr`); `None` where [`pearson`] is.
pub fn spearman(x: &[f64], y: &[f64]) -> Option<f64> {
    pearson(&ranks(x), &ranks(y))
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
    fn ranks_average_ties_and_spearman_matches_scipy() {
        assert_eq!(ranks(&[10.0, 30.0, 20.0, 20.0]), vec![1.0, 4.0, 2.5, 2.5]);
        // scipy.stats.spearmanr([1, 2, 3, 4, 5], [5, 6, 7, 8, 7]) = 0.8207826816681233
        let r = spearman(&[1.0, 2.0, 3.0, 4.0, 5.0], &[5.0, 6.0, 7.0, 8.0, 7.0]).unwrap();
        assert!((r - 0.820_782_681_668_123_3).abs() < 1e-12, "{r}");
        // Monotone but not linear: Spearman 1, Pearson below.
        let x = [1.0, 2.0, 3.0, 4.0];
        let y = [1.0, 8.0, 27.0, 64.0];
        assert!((spearman(&x, &y).unwrap() - 1.0).abs() < 1e-12);
        assert!(pearson(&x, &y).unwrap() < 0.99);
        assert_eq!(spearman(&x, &[2.0; 4]), None);
        assert_eq!(spearman(&x, &y[..3]), None);
    }

    #[test]
    fn summary_of_timings() {
        let s = Summary::of(&[0.3, 0.1, 0.2, 0.5]);
        assert_eq!((s.median, s.min, s.max), (0.25, 0.1, 0.5));
        assert!(Summary::of(&[]).median.is_nan());
    }
}
