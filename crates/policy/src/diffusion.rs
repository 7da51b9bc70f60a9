//! The diffusion policy: a conditional U-Net noise predictor over action chunks, sampled with DDPM or
//! DDIM, with observation and action normalisers fitted on the demonstrations.
//!
//! ## Time convention (which predicted actions are executed)
//! At inference step `t` the policy conditions on the observations `o[t - n_obs + 1 ..= t]` and predicts
//! a chunk `a[t - n_obs + 1 .. t - n_obs + 1 + horizon]`, i.e. the chunk starts at the oldest observed
//! step, as in the reference diffusion policy. With the defaults (`n_obs = 2`, `horizon = 16`,
//! `n_action_steps = 8`) the chunk is `a[t-1 .. t+15]` and the executed actions are
//! **`pred[1..9]`** ([`DiffusionPolicyConfig::executed_range`]), not `pred[0..8]`. Consecutive
//! inference steps are `n_action_steps` apart, so the chunk of step `t + k` overlaps the chunk of step
//! `t` at `prev[k..h]` = `curr[0..h-k]` (what STAC compares).

use std::ops::Range;
use std::path::{Path, PathBuf};

use rand::RngCore;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use vigil_core::{ChunkBatch, ChunkPolicy};
use vigil_nn::normalizer::RangeNormalizer;
use vigil_nn::params::{ParamSet, read_safetensors, write_safetensors};
use vigil_nn::scheduler::{NoiseSchedule, Sampler, ScheduleConfig};
use vigil_nn::unet::{ConditionalUnet1D, UnetConfig};

use crate::PolicyError;

/// File names inside a policy directory.
pub const CONFIG_FILE: &str = "policy.json";
/// The EMA weights used for inference (PyTorch names and layouts).
pub const WEIGHTS_FILE: &str = "model.safetensors";

/// Everything that defines a diffusion policy (saved as `policy.json` beside its weights).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiffusionPolicyConfig {
    /// Dataset column of the observation (e.g. `observation.keypoints`).
    pub obs_key: String,
    /// Dataset column of the action.
    pub action_key: String,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub action_dim: usize,
    /// Predicted chunk length `h` (16).
    pub horizon: usize,
    /// Observations conditioned on (2).
    pub n_obs_steps: usize,
    /// Actions executed per inference step `k` (8).
    pub n_action_steps: usize,
    /// The noise predictor.
    pub unet: UnetConfig,
    /// The noise schedule (training).
    pub schedule: ScheduleConfig,
    /// The default inference sampler (`ddim-10`).
    pub sampler: Sampler,
    /// Observation normaliser (fitted on the training data).
    pub obs_normalizer: RangeNormalizer,
    /// Action normaliser.
    pub action_normalizer: RangeNormalizer,
}

impl DiffusionPolicyConfig {
    /// Index of the first executed action in a predicted chunk: `n_obs_steps - 1`.
    pub fn first_executed(&self) -> usize {
        self.n_obs_steps - 1
    }

    /// The executed indices of a predicted chunk: `n_obs - 1 .. n_obs - 1 + n_action_steps`.
    pub fn executed_range(&self) -> std::ops::Range<usize> {
        self.first_executed()..self.first_executed() + self.n_action_steps
    }

    /// Checks the sizes against each other.
    ///
    /// # Errors
    /// [`PolicyError::Config`] naming the field and value.
    pub fn check(&self) -> Result<(), PolicyError> {
        let bad = |m: String| Err(PolicyError::Config(m));
        if self.n_obs_steps == 0 || self.n_action_steps == 0 {
            return bad(format!(
                "n_obs_steps ({}) and n_action_steps ({}) must be positive",
                self.n_obs_steps, self.n_action_steps
            ));
        }
        if self.first_executed() + self.n_action_steps > self.horizon {
            return bad(format!(
                "n_obs_steps - 1 + n_action_steps = {} exceeds horizon {}",
                self.first_executed() + self.n_action_steps,
                self.horizon
            ));
        }
        if !self.horizon.is_multiple_of(self.unet.horizon_multiple()) {
            return bad(format!(
                "horizon {} must be a multiple of {} for down_dims {:?}",
                self.horizon,
                self.unet.horizon_multiple(),
                self.unet.down_dims
            ));
        }
        if self.unet.input_dim != self.action_dim
            || self.unet.global_cond_dim != self.obs_dim * self.n_obs_steps
        {
            return bad(format!(
                "unet input_dim {} / global_cond_dim {} do not match action_dim {} / obs_dim {} x n_obs_steps {}",
                self.unet.input_dim,
                self.unet.global_cond_dim,
                self.action_dim,
                self.obs_dim,
                self.n_obs_steps
            ));
        }
        if self.obs_normalizer.dim() != self.obs_dim
            || self.action_normalizer.dim() != self.action_dim
        {
            return bad("normaliser dimensions do not match obs_dim / action_dim".into());
        }
        Ok(self.unet.check()?)
    }
}

/// A diffusion policy ready to sample: architecture, (EMA) weights, schedule, normalisers.
#[derive(Debug, Clone)]
pub struct DiffusionPolicy {
    config: DiffusionPolicyConfig,
    net: ConditionalUnet1D,
    params: ParamSet,
    schedule: NoiseSchedule,
}

impl DiffusionPolicy {
    /// A policy with the given weights.
    ///
    /// # Errors
    /// [`PolicyError::Config`] if the config is inconsistent or `params` does not fit it.
    pub fn new(config: DiffusionPolicyConfig, params: ParamSet) -> Result<Self, PolicyError> {
        config.check()?;
        let (net, fresh) = ConditionalUnet1D::new(&config.unet)?;
        if fresh.len() != params.len() || fresh.num_scalars() != params.num_scalars() {
            return Err(PolicyError::Config(format!(
                "weights have {} tensors / {} values, the config's network {} / {}",
                params.len(),
                params.num_scalars(),
                fresh.len(),
                fresh.num_scalars()
            )));
        }
        let schedule = NoiseSchedule::new(&config.schedule);
        Ok(Self {
            config,
            net,
            params,
            schedule,
        })
    }

    /// Loads `policy.json` and `model.safetensors` from `dir`.
    ///
    /// # Errors
    /// [`PolicyError`] naming the file, field or tensor that is missing or wrong.
    pub fn load(dir: &Path) -> Result<Self, PolicyError> {
        let config_path = dir.join(CONFIG_FILE);
        let text = std::fs::read_to_string(&config_path).map_err(|source| PolicyError::Io {
            path: config_path.clone(),
            source,
        })?;
        let config: DiffusionPolicyConfig =
            serde_json::from_str(&text).map_err(|e| PolicyError::Parse {
                path: config_path.clone(),
                message: e.to_string(),
            })?;
        config.check().map_err(|e| PolicyError::Parse {
            path: config_path,
            message: e.to_string(),
        })?;
        let (_, mut params) = ConditionalUnet1D::new(&config.unet)?;
        let weights = dir.join(WEIGHTS_FILE);
        let (tensors, _) = read_safetensors(&weights)?;
        params.load_from(&tensors, "", &weights)?;
        Self::new(config, params)
    }

    /// Writes `policy.json` and `model.safetensors` into `dir` (each atomically).
    ///
    /// # Errors
    /// [`PolicyError::Io`] naming the path.
    pub fn save(&self, dir: &Path) -> Result<(), PolicyError> {
        save_policy(dir, &self.config, &self.params)
    }

    /// The config.
    pub fn config(&self) -> &DiffusionPolicyConfig {
        &self.config
    }

    /// The network.
    pub fn network(&self) -> &ConditionalUnet1D {
        &self.net
    }

    /// The weights.
    pub fn params(&self) -> &ParamSet {
        &self.params
    }

    /// The noise schedule.
    pub fn schedule(&self) -> &NoiseSchedule {
        &self.schedule
    }

    /// The conditioning vector of an observation window (`[n_obs, obs_dim]`, raw units): the window
    /// normalised and flattened, `[n_obs * obs_dim]`. This is also the policy's observation
    /// embedding (low-dimensional diffusion policy has no learned observation encoder).
    ///
    /// # Errors
    /// [`PolicyError::Shape`] if the window has the wrong length.
    pub fn embed_observation(&self, obs_window: &[f32]) -> Result<Vec<f32>, PolicyError> {
        let expected = self.config.n_obs_steps * self.config.obs_dim;
        if obs_window.len() != expected {
            return Err(PolicyError::Shape {
                what: "observation window".into(),
                expected,
                actual: obs_window.len(),
            });
        }
        let mut cond = obs_window.to_vec();
        self.config.obs_normalizer.normalize(&mut cond);
        Ok(cond)
    }

    /// Samples `batch` action chunks `[B, h, A]` (raw units) for one observation window with the
    /// configured sampler.
    ///
    /// # Errors
    /// [`PolicyError::Shape`] if the window has the wrong length.
    pub fn sample(
        &self,
        obs_window: &[f32],
        batch: usize,
        rng: &mut impl rand::Rng,
    ) -> Result<ChunkBatch, PolicyError> {
        self.sample_with(obs_window, batch, self.config.sampler, rng)
    }

    /// [`Self::sample`] with an explicit sampler.
    ///
    /// # Errors
    /// [`PolicyError::Shape`] if the window has the wrong length.
    pub fn sample_with(
        &self,
        obs_window: &[f32],
        batch: usize,
        sampler: Sampler,
        rng: &mut impl rand::Rng,
    ) -> Result<ChunkBatch, PolicyError> {
        let _span = tracing::debug_span!("diffusion_sample", batch, sampler = ?sampler).entered();
        let (h, a) = (self.config.horizon, self.config.action_dim);
        let noise: Vec<f32> = (0..batch * h * a)
            .map(|_| rng.sample::<f32, _>(StandardNormal))
            .collect();
        let mut x = self.denoise_from_noise(obs_window, &noise, batch, sampler, rng)?;
        self.config.action_normalizer.unnormalize(&mut x);
        Ok(ChunkBatch::new(x, batch, h, a)?)
    }

    /// Denoises given initial noise (`[B, h, A]`, normalised units, what [`Self::sample_with`] would
    /// draw) with `sampler`, conditioned on one observation window (raw units), and returns the chunks
    /// in normalised units. With DDIM this is deterministic, which is what comparing against another
    /// implementation needs; `rng` is read only by DDPM.
    ///
    /// # Errors
    /// [`PolicyError::Shape`] if the window or the noise has the wrong length.
    pub fn denoise_from_noise(
        &self,
        obs_window: &[f32],
        noise: &[f32],
        batch: usize,
        sampler: Sampler,
        rng: &mut impl rand::Rng,
    ) -> Result<Vec<f32>, PolicyError> {
        let cond = self.embed_observation(obs_window)?;
        let expected = batch * self.config.horizon * self.config.action_dim;
        if noise.len() != expected {
            return Err(PolicyError::Shape {
                what: "initial noise [B, h, A]".into(),
                expected,
                actual: noise.len(),
            });
        }
        let mut x = noise.to_vec();
        let start = self.schedule.len() - 1;
        self.denoise(&mut x, &cond, batch, sampler, start, rng)?;
        Ok(x)
    }

    /// The network's noise prediction for normalised chunks `x` (`[B, h, A]`) at diffusion timestep
    /// `t`, conditioned on one observation window (raw units).
    ///
    /// # Errors
    /// [`PolicyError::Shape`] if the window or `x` has the wrong length.
    pub fn predict_noise(
        &self,
        obs_window: &[f32],
        x: &[f32],
        t: usize,
        batch: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        let cond = self.embed_observation(obs_window)?;
        let global: Vec<f32> = cond
            .iter()
            .copied()
            .cycle()
            .take(batch * cond.len())
            .collect();
        let ts = vec![t as f32; batch];
        Ok(self
            .net
            .forward(&self.params, x, &ts, &global, batch, self.config.horizon)?)
    }

    /// Runs the reverse process in place on normalised chunks `x` (`[B, h, A]`) from timestep `start`
    /// (inclusive) down to 0, conditioned on one normalised conditioning vector.
    fn denoise(
        &self,
        x: &mut [f32],
        cond: &[f32],
        batch: usize,
        sampler: Sampler,
        start: usize,
        rng: &mut impl rand::Rng,
    ) -> Result<(), PolicyError> {
        let h = self.config.horizon;
        let global: Vec<f32> = cond
            .iter()
            .copied()
            .cycle()
            .take(batch * cond.len())
            .collect();
        let stochastic = matches!(sampler, Sampler::Ddpm);
        let mut noise = vec![0f32; x.len()];
        for t in self.schedule.timesteps_from(sampler, start) {
            let ts = vec![t as f32; batch];
            let eps = self.net.forward(&self.params, x, &ts, &global, batch, h)?;
            let c = self.schedule.step_coefficients(sampler, t);
            if stochastic && c.sigma > 0.0 {
                for z in &mut noise {
                    *z = rng.sample(StandardNormal);
                }
                self.schedule.step_in_place(&c, x, &eps, Some(&noise));
            } else {
                self.schedule.step_in_place(&c, x, &eps, None);
            }
        }
        Ok(())
    }

    /// The training loss of given chunks: for each chunk (raw units, `[B, h, A]`), the epsilon MSE
    /// averaged over `draws` random diffusion timesteps and noises, conditioned on one observation
    /// window. Returns one loss per chunk (the DDPM-loss score of the baseline detectors).
    ///
    /// # Errors
    /// [`PolicyError::Shape`] on mismatched inputs.
    pub fn ddpm_loss(
        &self,
        obs_window: &[f32],
        chunks: &ChunkBatch,
        draws: usize,
        rng: &mut impl rand::Rng,
    ) -> Result<Vec<f32>, PolicyError> {
        let cond = self.embed_observation(obs_window)?;
        let [batch, h, a] = chunks.shape();
        self.check_chunk_shape(h, a)?;
        let mut x0 = chunks.as_slice().to_vec();
        self.config.action_normalizer.normalize(&mut x0);
        let n = batch * draws;
        let per = h * a;
        let mut noisy = Vec::with_capacity(n * per);
        let mut eps = Vec::with_capacity(n * per);
        let mut ts = Vec::with_capacity(n);
        for b in 0..batch {
            for _ in 0..draws {
                let t = rng.random_range(0..self.schedule.len());
                let (sa, sb) = self.schedule.noising(t);
                ts.push(t as f32);
                for v in &x0[b * per..(b + 1) * per] {
                    let e: f32 = rng.sample(StandardNormal);
                    eps.push(e);
                    noisy.push(sa as f32 * v + sb as f32 * e);
                }
            }
        }
        let global: Vec<f32> = cond.iter().copied().cycle().take(n * cond.len()).collect();
        let pred = self.net.forward(&self.params, &noisy, &ts, &global, n, h)?;
        let mut losses = vec![0f32; batch];
        for (i, (p, e)) in pred.chunks(per).zip(eps.chunks(per)).enumerate() {
            let mse: f32 =
                p.iter().zip(e).map(|(p, e)| (p - e) * (p - e)).sum::<f32>() / per as f32;
            losses[i / draws] += mse / draws as f32;
        }
        Ok(losses)
    }

    /// Diffusion reconstruction: noises each chunk to depth `depth` (a training timestep), denoises
    /// it back with `sampler` conditioned on the window, and returns the reconstructions (raw units)
    /// and the per-chunk mean squared reconstruction error in normalised units.
    ///
    /// # Errors
    /// [`PolicyError::Shape`] on mismatched inputs or a depth beyond the schedule.
    pub fn reconstruct(
        &self,
        obs_window: &[f32],
        chunks: &ChunkBatch,
        depth: usize,
        sampler: Sampler,
        rng: &mut impl rand::Rng,
    ) -> Result<(ChunkBatch, Vec<f32>), PolicyError> {
        let cond = self.embed_observation(obs_window)?;
        let [batch, h, a] = chunks.shape();
        self.check_chunk_shape(h, a)?;
        if depth >= self.schedule.len() {
            return Err(PolicyError::Shape {
                what: "reconstruction depth".into(),
                expected: self.schedule.len() - 1,
                actual: depth,
            });
        }
        let mut x0 = chunks.as_slice().to_vec();
        self.config.action_normalizer.normalize(&mut x0);
        let (sa, sb) = self.schedule.noising(depth);
        let mut x: Vec<f32> = x0
            .iter()
            .map(|v| sa as f32 * v + sb as f32 * rng.sample::<f32, _>(StandardNormal))
            .collect();
        self.denoise(&mut x, &cond, batch, sampler, depth, rng)?;
        let per = h * a;
        let errors = x
            .chunks(per)
            .zip(x0.chunks(per))
            .map(|(r, o)| r.iter().zip(o).map(|(r, o)| (r - o) * (r - o)).sum::<f32>() / per as f32)
            .collect();
        self.config.action_normalizer.unnormalize(&mut x);
        Ok((ChunkBatch::new(x, batch, h, a)?, errors))
    }

    fn check_chunk_shape(&self, h: usize, a: usize) -> Result<(), PolicyError> {
        if h != self.config.horizon || a != self.config.action_dim {
            return Err(PolicyError::Shape {
                what: "chunk horizon x action_dim".into(),
                expected: self.config.horizon * self.config.action_dim,
                actual: h * a,
            });
        }
        Ok(())
    }
}

/// The diffusion policy as a [`ChunkPolicy`], sampling with its configured sampler.
impl ChunkPolicy for DiffusionPolicy {
    type Error = PolicyError;

    fn horizon(&self) -> usize {
        self.config.horizon
    }

    fn action_dim(&self) -> usize {
        self.config.action_dim
    }

    fn obs_dim(&self) -> usize {
        self.config.obs_dim
    }

    fn n_obs_steps(&self) -> usize {
        self.config.n_obs_steps
    }

    fn executed_range(&self) -> Range<usize> {
        self.config.executed_range()
    }

    fn sample_chunks(
        &self,
        obs_window: &[f32],
        n: usize,
        mut rng: &mut dyn RngCore,
    ) -> Result<ChunkBatch, PolicyError> {
        self.sample_with(obs_window, n, self.config.sampler, &mut rng)
    }
}

impl DiffusionPolicy {
    /// This policy as a [`ChunkPolicy`] that samples with `sampler` instead of its configured one.
    pub fn with_sampler(&self, sampler: Sampler) -> WithSampler<'_> {
        WithSampler {
            policy: self,
            sampler,
        }
    }
}

/// A [`DiffusionPolicy`] with a sampler override ([`DiffusionPolicy::with_sampler`]).
#[derive(Debug, Clone, Copy)]
pub struct WithSampler<'a> {
    policy: &'a DiffusionPolicy,
    sampler: Sampler,
}

impl WithSampler<'_> {
    /// The sampler used.
    pub fn sampler(&self) -> Sampler {
        self.sampler
    }
}

impl ChunkPolicy for WithSampler<'_> {
    type Error = PolicyError;

    fn horizon(&self) -> usize {
        self.policy.config.horizon
    }

    fn action_dim(&self) -> usize {
        self.policy.config.action_dim
    }

    fn obs_dim(&self) -> usize {
        self.policy.config.obs_dim
    }

    fn n_obs_steps(&self) -> usize {
        self.policy.config.n_obs_steps
    }

    fn executed_range(&self) -> Range<usize> {
        self.policy.config.executed_range()
    }

    fn sample_chunks(
        &self,
        obs_window: &[f32],
        n: usize,
        mut rng: &mut dyn RngCore,
    ) -> Result<ChunkBatch, PolicyError> {
        self.policy
            .sample_with(obs_window, n, self.sampler, &mut rng)
    }
}

/// Writes a policy directory: `policy.json` and `model.safetensors`, each atomically.
///
/// # Errors
/// [`PolicyError::Io`] naming the path.
pub fn save_policy(
    dir: &Path,
    config: &DiffusionPolicyConfig,
    params: &ParamSet,
) -> Result<(), PolicyError> {
    std::fs::create_dir_all(dir).map_err(|source| PolicyError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let text = serde_json::to_string_pretty(config).expect("config serialises");
    vigil_nn::write_atomic(&dir.join(CONFIG_FILE), text.as_bytes())?;
    write_safetensors(&dir.join(WEIGHTS_FILE), &params.torch_tensors(""), None)?;
    Ok(())
}

/// The path of a policy directory's weights.
pub fn weights_path(dir: &Path) -> PathBuf {
    dir.join(WEIGHTS_FILE)
}

/// The baseline detectors' view of the policy. Reconstruction denoises back with DDPM steps from the
/// given depth (every training timestep down to 0), as the reference baseline does.
impl vigil_core::DiffusionScoring for DiffusionPolicy {
    fn horizon(&self) -> usize {
        self.config.horizon
    }

    fn action_dim(&self) -> usize {
        self.config.action_dim
    }

    fn ddpm_loss(
        &self,
        obs_window: &[f32],
        chunks: &ChunkBatch,
        draws: usize,
        seed: u64,
    ) -> Result<Vec<f32>, vigil_core::BoxError> {
        let mut rng = vigil_core::rng::seeded(seed);
        Ok(DiffusionPolicy::ddpm_loss(
            self, obs_window, chunks, draws, &mut rng,
        )?)
    }

    fn reconstruction_error(
        &self,
        obs_window: &[f32],
        chunks: &ChunkBatch,
        depth: usize,
        seed: u64,
    ) -> Result<Vec<f32>, vigil_core::BoxError> {
        let mut rng = vigil_core::rng::seeded(seed);
        let (_, errors) = self.reconstruct(obs_window, chunks, depth, Sampler::Ddpm, &mut rng)?;
        Ok(errors)
    }

    fn observation_embedding(&self, obs_window: &[f32]) -> Result<Vec<f32>, vigil_core::BoxError> {
        Ok(self.embed_observation(obs_window)?)
    }
}

impl DiffusionPolicy {
    /// The network inputs of the attribution output function for one sample: the normalised
    /// conditioning (`[n_obs * obs_dim]`) and, per draw, the noised normalised chunk
    /// `sqrt(abar_t) x0 + sqrt(1 - abar_t) noise` (`[D, h, A]`). `obs_window` and `chunk` are raw.
    ///
    /// # Errors
    /// [`PolicyError::Shape`] on mismatched inputs, [`PolicyError::Config`] for a timestep beyond the
    /// schedule.
    pub fn output_function_inputs(
        &self,
        obs_window: &[f32],
        chunk: &[f32],
        timesteps: &[usize],
        noise: &[f32],
    ) -> Result<(Vec<f32>, Vec<f32>), PolicyError> {
        let cond = self.embed_observation(obs_window)?;
        let per = self.config.horizon * self.config.action_dim;
        if chunk.len() != per {
            return Err(PolicyError::Shape {
                what: "action chunk".into(),
                expected: per,
                actual: chunk.len(),
            });
        }
        if noise.len() != timesteps.len() * per {
            return Err(PolicyError::Shape {
                what: "draw noise [D, h, A]".into(),
                expected: timesteps.len() * per,
                actual: noise.len(),
            });
        }
        if let Some(&t) = timesteps.iter().find(|&&t| t >= self.schedule.len()) {
            return Err(PolicyError::Config(format!(
                "draw timestep {t} is beyond the schedule's {} steps",
                self.schedule.len()
            )));
        }
        let mut x0 = chunk.to_vec();
        self.config.action_normalizer.normalize(&mut x0);
        let mut noisy = Vec::with_capacity(noise.len());
        for (&t, e) in timesteps.iter().zip(noise.chunks(per)) {
            let (sa, sb) = self.schedule.noising(t);
            noisy.extend(x0.iter().zip(e).map(|(v, e)| sa as f32 * v + sb as f32 * e));
        }
        Ok((cond, noisy))
    }
}

/// The attribution view of the policy (CUPID's TRAK features): the gradient of `l_square`, the mean
/// over the draws of the mean over the chunk's elements of `eps_theta(noisy, obs, t)^2`, with respect
/// to every parameter of the noise-prediction network, flattened in PyTorch order and layout.
/// The attribution's output function of a batch of noise predictions: the mean of their squares.
fn l_square(pred: &[f32]) -> f32 {
    pred.iter().map(|v| v * v).sum::<f32>() / pred.len() as f32
}

/// The network's batch for the output function of one sample, one row per (timestep, noise) draw.
struct DrawBatch {
    /// The noised chunks, `[D, h, A]`.
    noisy: Vec<f32>,
    /// The timesteps, `[D]`.
    timesteps: Vec<f32>,
    /// The conditioning repeated, `[D, cond]`.
    global: Vec<f32>,
}

impl DiffusionPolicy {
    /// The [`DrawBatch`] of one sample.
    fn draw_batch(
        &self,
        obs_window: &[f32],
        chunk: &[f32],
        timesteps: &[usize],
        noise: &[f32],
    ) -> Result<DrawBatch, PolicyError> {
        let draws = timesteps.len();
        if draws == 0 {
            return Err(PolicyError::Config(
                "the output function needs at least one draw".into(),
            ));
        }
        let (cond, noisy) = self.output_function_inputs(obs_window, chunk, timesteps, noise)?;
        let global: Vec<f32> = cond
            .iter()
            .copied()
            .cycle()
            .take(draws * cond.len())
            .collect();
        Ok(DrawBatch {
            noisy,
            timesteps: timesteps.iter().map(|&t| t as f32).collect(),
            global,
        })
    }
}

impl vigil_core::OutputGradient for DiffusionPolicy {
    fn num_params(&self) -> usize {
        self.params.num_scalars()
    }

    fn sample_layout(&self) -> vigil_core::SampleLayout {
        vigil_core::SampleLayout {
            obs_key: self.config.obs_key.clone(),
            action_key: self.config.action_key.clone(),
            obs_dim: self.config.obs_dim,
            action_dim: self.config.action_dim,
            n_obs_steps: self.config.n_obs_steps,
            horizon: self.config.horizon,
            n_action_steps: self.config.n_action_steps,
        }
    }

    fn diffusion_steps(&self) -> usize {
        self.schedule.len()
    }

    fn model_id(&self) -> String {
        use sha2::Digest as _;
        let mut h = sha2::Sha256::new();
        for p in self.params.params() {
            h.update(p.name.as_bytes());
            for v in &p.data {
                h.update(v.to_le_bytes());
            }
        }
        h.finalize().iter().fold(String::new(), |mut s, b| {
            use std::fmt::Write as _;
            let _ = write!(s, "{b:02x}");
            s
        })
    }

    fn param_order(&self) -> Vec<(String, Vec<usize>)> {
        self.params
            .params()
            .iter()
            .map(|p| (p.name.clone(), p.torch_shape.clone()))
            .collect()
    }

    fn output_gradient(
        &self,
        obs_window: &[f32],
        chunk: &[f32],
        timesteps: &[usize],
        noise: &[f32],
        grad: &mut [f32],
    ) -> Result<f32, vigil_core::BoxError> {
        let p = self.params.num_scalars();
        if grad.len() != p {
            return Err(Box::new(PolicyError::Shape {
                what: "gradient buffer".into(),
                expected: p,
                actual: grad.len(),
            }));
        }
        let DrawBatch {
            noisy,
            timesteps: ts,
            global,
        } = self.draw_batch(obs_window, chunk, timesteps, noise)?;
        let draws = ts.len();
        let (pred, tape) = self.net.forward_train(
            &self.params,
            &noisy,
            &ts,
            &global,
            draws,
            self.config.horizon,
        )?;
        // f = (1/D) sum_d mean_e pred^2, so df/dpred = 2 pred / (D * h * A).
        let n = pred.len() as f32;
        let value = l_square(&pred);
        let dy: Vec<f32> = pred.iter().map(|v| 2.0 * v / n).collect();
        let mut grads = self.params.zeros_like();
        self.net.backward(&self.params, &mut grads, tape, &dy);
        self.params.flatten_torch(&grads, grad);
        Ok(value)
    }

    fn output_values(
        &self,
        obs_window: &[f32],
        chunk: &[f32],
        timesteps: &[usize],
        noise: &[f32],
    ) -> Result<vigil_core::OutputValues, vigil_core::BoxError> {
        let DrawBatch {
            noisy,
            timesteps: ts,
            global,
        } = self.draw_batch(obs_window, chunk, timesteps, noise)?;
        let draws = ts.len();
        let pred = self.net.forward(
            &self.params,
            &noisy,
            &ts,
            &global,
            draws,
            self.config.horizon,
        )?;
        // Both are means over the draws of means over the chunk's elements, so one division by all
        // the elements.
        let n = pred.len() as f32;
        let output = l_square(&pred);
        let loss = pred
            .iter()
            .zip(noise)
            .map(|(p, e)| (p - e) * (p - e))
            .sum::<f32>()
            / n;
        Ok(vigil_core::OutputValues { output, loss })
    }
}
