//! Action chunks: the `[h, A]` block a policy predicts at one inference step, and `[B, h, A]` batches.

use crate::{Error, Result};

/// A chunk of `horizon` actions of dimension `action_dim`, stored row-major: `[h, A]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionChunk {
    values: Vec<f32>, // [h, A]
    horizon: usize,
    action_dim: usize,
}

impl ActionChunk {
    /// Wraps a flat `[h, A]` buffer.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] when `values.len() != horizon * action_dim`.
    pub fn new(values: Vec<f32>, horizon: usize, action_dim: usize) -> Result<Self> {
        if values.len() != horizon * action_dim {
            return Err(Error::ShapeMismatch {
                what: "action chunk",
                shape: vec![horizon, action_dim],
                expected: horizon * action_dim,
                actual: values.len(),
            });
        }
        Ok(Self {
            values,
            horizon,
            action_dim,
        })
    }

    /// Prediction horizon `h`.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// Action dimension `A`.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// Action `i` of the chunk (`[A]`). Panics if `i >= h`.
    pub fn action(&self, i: usize) -> &[f32] {
        &self.values[i * self.action_dim..(i + 1) * self.action_dim]
    }

    /// The flat `[h, A]` values.
    pub fn as_slice(&self) -> &[f32] {
        &self.values
    }
}

/// A batch of `B` sampled chunks, `[B, h, A]` row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct ChunkBatch {
    values: Vec<f32>, // [B, h, A]
    batch: usize,
    horizon: usize,
    action_dim: usize,
}

impl ChunkBatch {
    /// Wraps a flat `[B, h, A]` buffer.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] when the length is not `B * h * A`.
    pub fn new(values: Vec<f32>, batch: usize, horizon: usize, action_dim: usize) -> Result<Self> {
        let expected = batch * horizon * action_dim;
        if values.len() != expected {
            return Err(Error::ShapeMismatch {
                what: "chunk batch",
                shape: vec![batch, horizon, action_dim],
                expected,
                actual: values.len(),
            });
        }
        Ok(Self {
            values,
            batch,
            horizon,
            action_dim,
        })
    }

    /// The shape `[B, h, A]`.
    pub fn shape(&self) -> [usize; 3] {
        [self.batch, self.horizon, self.action_dim]
    }

    /// Sample `b` as a `[h, A]` slice.
    pub fn sample(&self, b: usize) -> &[f32] {
        let n = self.horizon * self.action_dim;
        &self.values[b * n..(b + 1) * n]
    }

    /// The flat `[B, h, A]` values.
    pub fn as_slice(&self) -> &[f32] {
        &self.values
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunk_shape_is_checked() {
        assert!(ActionChunk::new(vec![0.0; 5], 2, 2).is_err());
        let c = ActionChunk::new((0..6).map(|v| v as f32).collect(), 3, 2).unwrap();
        assert_eq!(c.action(2), &[4.0, 5.0]);
        let err = ChunkBatch::new(vec![0.0; 7], 2, 2, 2)
            .unwrap_err()
            .to_string();
        assert!(err.contains("[2, 2, 2]") && err.contains('7'), "{err}");
    }

    #[test]
    fn batch_sample_slices() {
        let b = ChunkBatch::new((0..12).map(|v| v as f32).collect(), 2, 3, 2).unwrap();
        assert_eq!(b.shape(), [2, 3, 2]);
        assert_eq!(b.sample(1), &[6.0, 7.0, 8.0, 9.0, 10.0, 11.0]);
    }
}
