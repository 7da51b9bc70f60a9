//! What data attribution (TRAK-style influence functions, `vigil-curate`) needs from a policy.
//!
//! CUPID (thesis ch. 3) scores every training sample and every rollout sample by the gradient of a
//! scalar *output function* of the model with respect to its parameters. For a diffusion policy the
//! output function is the label-free `l_square` of the thesis (app. C): the mean over `D` random
//! (timestep, noise) draws of the mean over the chunk's elements of `eps_theta(noisy, obs, t)^2`.
//! [`OutputGradient`] is that gradient for one sample, so that `vigil-curate` depends on no policy crate
//! and a user's own policy can be curated too.
//!
//! A *sample* is one observation window and one action chunk, as the policy is trained on them:
//! [`SampleLayout`] says how they are cut from a demonstration ([`training_windows`], [`gather_window`]:
//! the reference's padding with the first / last frame) and how long they are.

use serde::{Deserialize, Serialize};

use crate::BoxError;

/// How a policy's training samples are cut from an episode, and their sizes.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SampleLayout {
    /// Dataset column of the observations (`[obs_dim]` per frame).
    pub obs_key: String,
    /// Dataset column of the actions (`[action_dim]` per frame).
    pub action_key: String,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension `A`.
    pub action_dim: usize,
    /// Observations per window, `n_obs`.
    pub n_obs_steps: usize,
    /// Actions per chunk, `h`.
    pub horizon: usize,
    /// Actions executed per chunk, `n_action` (it sets how far past the end windows reach).
    pub n_action_steps: usize,
}

impl SampleLayout {
    /// Length of one flattened observation window, `n_obs * obs_dim`.
    pub fn window_len(&self) -> usize {
        self.n_obs_steps * self.obs_dim
    }

    /// Length of one flattened chunk, `h * A`.
    pub fn chunk_len(&self) -> usize {
        self.horizon * self.action_dim
    }
}

/// The start indices of the training windows of an episode of `len` frames:
/// `[-(n_obs - 1), len - h + n_action - 1]` (at least the first), the reference diffusion policy's
/// padding of up to `n_obs - 1` frames before the episode and `n_action - 1` after it.
pub fn training_windows(len: usize, layout: &SampleLayout) -> std::ops::RangeInclusive<i64> {
    let len = i64::try_from(len).unwrap_or(i64::MAX);
    let lo = -(i64::try_from(layout.n_obs_steps).unwrap_or(1) - 1);
    let hi = len - i64::try_from(layout.horizon).unwrap_or(0)
        + i64::try_from(layout.n_action_steps).unwrap_or(0)
        - 1;
    lo..=hi.max(lo)
}

/// Appends the observation window (`[n_obs, obs_dim]`) and the action chunk (`[h, A]`) of the window
/// starting at frame `start` of an episode (`obs`: `[len, obs_dim]`, `actions`: `[len, A]`), frames
/// before the start and after the end clamped to the first / last one.
pub fn gather_window(
    obs: &[f32],
    actions: &[f32],
    start: i64,
    layout: &SampleLayout,
    window: &mut Vec<f32>,
    chunk: &mut Vec<f32>,
) {
    let (od, ad) = (layout.obs_dim, layout.action_dim);
    let len = obs.len() / od.max(1);
    let last = i64::try_from(len).unwrap_or(i64::MAX) - 1;
    let frame = |i: usize| {
        usize::try_from((start + i64::try_from(i).unwrap_or(0)).clamp(0, last.max(0))).unwrap_or(0)
    };
    for i in 0..layout.n_obs_steps {
        let t = frame(i);
        window.extend_from_slice(&obs[t * od..(t + 1) * od]);
    }
    for i in 0..layout.horizon {
        let t = frame(i);
        chunk.extend_from_slice(&actions[t * ad..(t + 1) * ad]);
    }
}

/// The gradient of a policy's scalar output function for one sample, with respect to the parameters
/// the attribution differentiates (for the diffusion policy: the whole noise-prediction network).
///
/// Implementations are deterministic: the same sample and draws give the same gradient bits.
pub trait OutputGradient: Sync {
    /// Number of parameters differentiated, `p` (the length of a gradient).
    fn num_params(&self) -> usize;

    /// How samples are cut and how long they are.
    fn sample_layout(&self) -> SampleLayout;

    /// Number of diffusion timesteps `T`: draws take timesteps in `[0, T)`.
    fn diffusion_steps(&self) -> usize;

    /// A fingerprint of the parameters (hex), so that features of one model are never scored against
    /// another's.
    fn model_id(&self) -> String;

    /// The names and shapes of the parameter tensors in the order a gradient is flattened (each
    /// tensor row-major in the framework's usual layout, e.g. PyTorch's).
    fn param_order(&self) -> Vec<(String, Vec<usize>)>;

    /// Writes into `grad` (length [`Self::num_params`]) the gradient of the output function of one
    /// sample and returns the function's value. `obs_window` is `[n_obs, obs_dim]` and `chunk`
    /// `[h, A]`, both raw; `timesteps` holds the `D` draws' timesteps and `noise` their `[D, h, A]`
    /// standard-normal noises.
    ///
    /// # Errors
    /// Shape mismatches, a timestep beyond the schedule, or the policy's own failures.
    fn output_gradient(
        &self,
        obs_window: &[f32],
        chunk: &[f32],
        timesteps: &[usize],
        noise: &[f32],
        grad: &mut [f32],
    ) -> Result<f32, BoxError>;

    /// The output function's value and the training loss of one sample under the same draws,
    /// forward only (no gradient): what a model retrained on a subset of the demonstrations is
    /// measured by in the linear datamodeling score (`vigil_curate::lds`). Arguments as in
    /// [`Self::output_gradient`].
    ///
    /// # Errors
    /// As [`Self::output_gradient`].
    fn output_values(
        &self,
        obs_window: &[f32],
        chunk: &[f32],
        timesteps: &[usize],
        noise: &[f32],
    ) -> Result<OutputValues, BoxError>;
}

/// One sample's values under a model ([`OutputGradient::output_values`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OutputValues {
    /// The attribution's output function (for the diffusion policy `l_square`).
    pub output: f32,
    /// The training loss under the same draws (for the diffusion policy the mean over the draws of
    /// the mean squared error of the noise prediction against the draw's noise): lower means the
    /// model gives the sample's actions a higher likelihood.
    pub loss: f32,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout() -> SampleLayout {
        SampleLayout {
            obs_key: "o".into(),
            action_key: "a".into(),
            obs_dim: 1,
            action_dim: 1,
            n_obs_steps: 2,
            horizon: 4,
            n_action_steps: 2,
        }
    }

    #[test]
    fn windows_pad_with_the_first_and_last_frames() {
        let l = layout();
        assert_eq!(training_windows(5, &l), -1..=2);
        // A one-frame episode still has its first window.
        assert_eq!(training_windows(1, &l), -1..=-1);
        let obs = [0.0, 1.0, 2.0, 3.0, 4.0];
        let act = [10.0, 11.0, 12.0, 13.0, 14.0];
        let (mut w, mut c) = (Vec::new(), Vec::new());
        gather_window(&obs, &act, -1, &l, &mut w, &mut c);
        assert_eq!(w, [0.0, 0.0]);
        assert_eq!(c, [10.0, 10.0, 11.0, 12.0]);
        let (mut w, mut c) = (Vec::new(), Vec::new());
        gather_window(&obs, &act, 2, &l, &mut w, &mut c);
        assert_eq!(w, [2.0, 3.0]);
        assert_eq!(c, [12.0, 13.0, 14.0, 14.0]);
    }
}
