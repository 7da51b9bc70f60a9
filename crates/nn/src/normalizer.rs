//! Per-dimension affine normalisation to `[-1, 1]`, fitted on data (diffusion policy's "limits" mode).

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
}
