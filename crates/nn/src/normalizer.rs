//! Per-dimension normalisation fitted on data: affine to `[-1, 1]` ([`RangeNormalizer`], diffusion
//! policy's "limits" mode) or to zero mean and unit variance ([`StandardNormalizer`]).

use serde::{Deserialize, Serialize};

/// `y = x * scale + offset`, mapping each dimension's `[min, max]` onto `[-1, 1]`. A dimension whose
/// range is below `1e-4` gets scale 1 and is only centred.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RangeNormalizer {
    /// Per-dimension scale.
    pub scale: Vec<f32>,
    /// Per-dimension offset.
    pub offset: Vec<f32>,
}

impl RangeNormalizer {
    /// Fits on rows of `dim` values (`data.len()` a multiple of `dim`).
    ///
    /// # Panics
    /// If `dim` is zero.
    pub fn fit(data: &[f32], dim: usize) -> Self {
        assert!(dim > 0, "dimension must be positive");
        let mut lo = vec![f32::INFINITY; dim];
        let mut hi = vec![f32::NEG_INFINITY; dim];
        for row in data.chunks_exact(dim) {
            for (d, &v) in row.iter().enumerate() {
                lo[d] = lo[d].min(v);
                hi[d] = hi[d].max(v);
            }
        }
        let mut scale = vec![1f32; dim];
        let mut offset = vec![0f32; dim];
        for d in 0..dim {
            if !lo[d].is_finite() {
                continue;
            }
            let range = hi[d] - lo[d];
            if range < 1e-4 {
                offset[d] = -(lo[d] + hi[d]) / 2.0;
            } else {
                scale[d] = 2.0 / range;
                offset[d] = -1.0 - lo[d] * scale[d];
            }
        }
        Self { scale, offset }
    }

    /// Dimension.
    pub fn dim(&self) -> usize {
        self.scale.len()
    }

    /// Normalises rows in place.
    pub fn normalize(&self, data: &mut [f32]) {
        let dim = self.dim();
        for row in data.chunks_exact_mut(dim) {
            for (d, v) in row.iter_mut().enumerate() {
                *v = *v * self.scale[d] + self.offset[d];
            }
        }
    }

    /// Inverts [`Self::normalize`] in place.
    pub fn unnormalize(&self, data: &mut [f32]) {
        let dim = self.dim();
        for row in data.chunks_exact_mut(dim) {
            for (d, v) in row.iter_mut().enumerate() {
                *v = (*v - self.offset[d]) / self.scale[d];
            }
        }
    }
}

/// `y = (x - mean) / std` per dimension, with the population standard deviation floored at
/// [`StandardNormalizer::STD_FLOOR`] (so a constant dimension is only centred). Moments are
/// accumulated in f64.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StandardNormalizer {
    /// Per-dimension mean.
    pub mean: Vec<f32>,
    /// Per-dimension standard deviation (floored).
    pub std: Vec<f32>,
}

impl StandardNormalizer {
    /// Smallest standard deviation used.
    pub const STD_FLOOR: f32 = 1e-6;

    /// Fits on rows of `dim` values (`data.len()` a multiple of `dim`; no rows gives mean 0 and
    /// std 1).
    ///
    /// # Panics
    /// If `dim` is zero.
    #[allow(clippy::cast_precision_loss, clippy::cast_possible_truncation)]
    pub fn fit(data: &[f32], dim: usize) -> Self {
        assert!(dim > 0, "dimension must be positive");
        let n = data.len() / dim;
        if n == 0 {
            return Self {
                mean: vec![0.0; dim],
                std: vec![1.0; dim],
            };
        }
        let mut mean = vec![0f64; dim];
        for row in data.chunks_exact(dim) {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += f64::from(*v);
            }
        }
        for m in &mut mean {
            *m /= n as f64;
        }
        let mut var = vec![0f64; dim];
        for row in data.chunks_exact(dim) {
            for ((s, v), m) in var.iter_mut().zip(row).zip(&mean) {
                let e = f64::from(*v) - m;
                *s += e * e;
            }
        }
        Self {
            mean: mean.iter().map(|m| *m as f32).collect(),
            std: var
                .iter()
                .map(|s| ((s / n as f64).sqrt() as f32).max(Self::STD_FLOOR))
                .collect(),
        }
    }

    /// Normalises rows in place.
    pub fn normalize(&self, data: &mut [f32]) {
        for row in data.chunks_exact_mut(self.mean.len()) {
            for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = (*v - m) / s;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_the_range_onto_minus_one_one_and_back() {
        let data = vec![0.0, 5.0, 512.0, 5.0, 256.0, 5.0];
        let n = RangeNormalizer::fit(&data, 2);
        let mut x = data.clone();
        n.normalize(&mut x);
        assert_eq!(x[0], -1.0);
        assert_eq!(x[2], 1.0);
        assert_eq!(x[4], 0.0);
        assert_eq!(x[1], 0.0, "constant dimension is centred");
        n.unnormalize(&mut x);
        for (a, b) in x.iter().zip(&data) {
            assert!((a - b).abs() < 1e-4);
        }
    }

    #[test]
    fn standard_normalizer_gives_zero_mean_unit_variance_and_centres_constants() {
        let data = [1.0f32, 5.0, 3.0, 5.0, 5.0, 5.0];
        let n = StandardNormalizer::fit(&data, 2);
        assert_eq!(n.mean, vec![3.0, 5.0]);
        assert!((n.std[0] - (8.0f32 / 3.0).sqrt()).abs() < 1e-6);
        assert_eq!(n.std[1], StandardNormalizer::STD_FLOOR);
        let mut x = data;
        n.normalize(&mut x);
        assert!((x[0] + x[2] + x[4]).abs() < 1e-6);
        assert_eq!([x[1], x[3], x[5]], [0.0; 3]);
    }
}
