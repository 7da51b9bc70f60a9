//! The chunk-policy trait: what a receding-horizon runner needs from a policy that predicts action chunks.
//!
//! A chunk policy conditions on a window of the last `n_obs` observation feature vectors
//! (`[n_obs, obs_dim]`, flattened) and samples whole chunks of `h` actions (`[h, A]`). At every inference
//! step the runner samples `1 + B` chunks in one call: chunk 0 is executed (its
//! [`ChunkPolicy::executed_range`]), the other `B` are kept for the failure detectors. The trait lives in
//! `vigil-core` so that monitors, environments and planners can name it without depending on a policy
//! crate; the diffusion policy of `vigil-policy` implements it.

use std::ops::Range;

use rand::RngCore;

use crate::ChunkBatch;

/// A stochastic policy over action chunks.
///
/// # Shapes
/// - observation window: `[n_obs, obs_dim]` (raw units, flattened, oldest first)
/// - sampled chunks: `[n, h, A]` (raw units)
///
/// Sampling is deterministic given the RNG's state: the same window and the same stream give the same
/// chunks.
pub trait ChunkPolicy {
    /// The policy's own error type (bad window length, a numerical failure).
    type Error: std::error::Error + Send + Sync + 'static;

    /// Prediction horizon `h` (actions per chunk).
    fn horizon(&self) -> usize;

    /// Action dimension `A`.
    fn action_dim(&self) -> usize;

    /// Observation feature dimension (one row of the window).
    fn obs_dim(&self) -> usize;

    /// Observations conditioned on, `n_obs` (rows of the window).
    fn n_obs_steps(&self) -> usize;

    /// The indices of a chunk that are executed, in order (e.g. `1..9` for the diffusion policy's
    /// defaults: the chunk starts at the oldest observed step). Within `0..horizon`.
    fn executed_range(&self) -> Range<usize>;

    /// Samples `n` chunks `[n, h, A]` for one observation window `[n_obs, obs_dim]`, drawing all noise
    /// from `rng`.
    ///
    /// # Errors
    /// A window of the wrong length, or the policy's own failures.
    fn sample_chunks(
        &self,
        obs_window: &[f32],
        n: usize,
        rng: &mut dyn RngCore,
    ) -> Result<ChunkBatch, Self::Error>;
}

impl<P: ChunkPolicy + ?Sized> ChunkPolicy for &P {
    type Error = P::Error;

    fn horizon(&self) -> usize {
        (**self).horizon()
    }

    fn action_dim(&self) -> usize {
        (**self).action_dim()
    }

    fn obs_dim(&self) -> usize {
        (**self).obs_dim()
    }

    fn n_obs_steps(&self) -> usize {
        (**self).n_obs_steps()
    }

    fn executed_range(&self) -> Range<usize> {
        (**self).executed_range()
    }

    fn sample_chunks(
        &self,
        obs_window: &[f32],
        n: usize,
        rng: &mut dyn RngCore,
    ) -> Result<ChunkBatch, Self::Error> {
        (**self).sample_chunks(obs_window, n, rng)
    }
}

#[cfg(test)]
mod tests {
    use rand::Rng as _;

    use super::*;

    /// Chunks of constant actions equal to the window's mean plus uniform noise.
    struct MeanPolicy;

    impl ChunkPolicy for MeanPolicy {
        type Error = crate::Error;

        fn horizon(&self) -> usize {
            3
        }

        fn action_dim(&self) -> usize {
            1
        }

        fn obs_dim(&self) -> usize {
            1
        }

        fn n_obs_steps(&self) -> usize {
            2
        }

        fn executed_range(&self) -> Range<usize> {
            1..3
        }

        fn sample_chunks(
            &self,
            obs_window: &[f32],
            n: usize,
            rng: &mut dyn RngCore,
        ) -> Result<ChunkBatch, crate::Error> {
            let mean = obs_window.iter().sum::<f32>() / obs_window.len() as f32;
            let values = (0..n * 3).map(|_| mean + rng.random::<f32>()).collect();
            ChunkBatch::new(values, n, 3, 1)
        }
    }

    #[test]
    fn a_reference_is_a_chunk_policy_and_sampling_follows_the_rng() {
        fn sample_via<P: ChunkPolicy>(p: P, seed: u64) -> ChunkBatch {
            p.sample_chunks(&[1.0, 3.0], 2, &mut crate::rng::seeded(seed))
                .unwrap()
        }
        fn range_via<P: ChunkPolicy>(p: P) -> Range<usize> {
            p.executed_range()
        }
        let a = sample_via(MeanPolicy, 5);
        assert_eq!(a.shape(), [2, 3, 1]);
        assert_eq!(a, sample_via(&MeanPolicy, 5), "same stream, same chunks");
        assert_ne!(a, sample_via(&MeanPolicy, 6));
        assert!(a.as_slice().iter().all(|v| (2.0..3.0).contains(v)));
        assert_eq!(range_via(&MeanPolicy), 1..3);
    }
}
