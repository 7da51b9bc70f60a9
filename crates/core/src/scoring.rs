//! What the model-based baseline failure detectors need from a diffusion policy.
//!
//! `vigil-monitor` scores recorded rollouts with these methods (the DDPM-loss, reconstruction and
//! embedding baselines of the thesis's Sentinel evaluation) without depending on a policy crate; any
//! policy that implements [`DiffusionScoring`] can be monitored with them, including one a user brings.

use crate::ChunkBatch;

/// A boxed error, so that the trait stays object-safe for any policy's own error type.
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// The internals of a denoising-diffusion action policy that the baseline detectors use.
///
/// Chunks are in raw action units, `[B, h, A]`; observation windows are `[n_obs, obs_dim]`, raw,
/// flattened. Every method is deterministic given `seed`.
pub trait DiffusionScoring: Sync {
    /// Prediction horizon `h`.
    fn horizon(&self) -> usize;

    /// Action dimension `A`.
    fn action_dim(&self) -> usize;

    /// Per chunk: the training loss (epsilon MSE, normalised units) averaged over `draws` random
    /// diffusion timesteps and noises, conditioned on `obs_window`.
    ///
    /// # Errors
    /// Shape mismatches or the policy's own failures.
    fn ddpm_loss(
        &self,
        obs_window: &[f32],
        chunks: &ChunkBatch,
        draws: usize,
        seed: u64,
    ) -> Result<Vec<f32>, BoxError>;

    /// Per chunk: the mean squared error (normalised units) between the chunk and its reconstruction
    /// after noising it to diffusion timestep `depth` and denoising it back conditioned on `obs_window`.
    ///
    /// # Errors
    /// Shape mismatches, a depth beyond the schedule, or the policy's own failures.
    fn reconstruction_error(
        &self,
        obs_window: &[f32],
        chunks: &ChunkBatch,
        depth: usize,
        seed: u64,
    ) -> Result<Vec<f32>, BoxError>;

    /// The policy's embedding of an observation window (what it conditions on).
    ///
    /// # Errors
    /// Shape mismatches.
    fn observation_embedding(&self, obs_window: &[f32]) -> Result<Vec<f32>, BoxError>;
}
