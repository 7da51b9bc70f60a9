//! Every score function of the evaluation, over recorded rollouts, in one cumulative / threshold framework.
//!
//! Each [`ScoreKind`] gives a per-inference-step score `s_t >= 0` (or `None` where it is undefined: the
//! first step of a temporal score); the detector sums them, `eta_t = sum_{i <= t} s_i`, and flags the
//! episode when `eta_t` exceeds the calibrated threshold. Notation: `x_t^b` is sampled chunk `b` of step
//! `t` (`[h, A]`), `a_t` the executed chunk, `o_t` the observation window, `k` the execution horizon.
//!
//! | name | `s_t` | needs |
//! | --- | --- | --- |
//! | `stac-mmd`, `stac-fkl`, `stac-rkl` | STAC distance between `x_{t-1}[k..h]` and `x_t[0..h-k]` ([`crate::stac`]) | samples |
//! | `output-variance` | mean over the kept `(step, dim)` entries of the variance across the `B` samples of step `t` | samples |
//! | `temporal-min` | `min_b ||a_{t-1}[k..h] - x_t^b[0..h-k]||_2` (non-distributional: the executed chunk against each sample) | samples |
//! | `ddpm-loss` | mean over `S` samples of the policy's epsilon MSE at `draws` random timesteps, conditioned on `o_t` | policy |
//! | `temporal-ddpm-loss` | the same on `[a_{t-1}[0..k], x_t^b[0..h-k]]`, conditioned on `o_{t-1}` | policy |
//! | `recon` | mean over `S` samples and the depths of the reconstruction MSE after noising to each depth and denoising back (DDPM steps), conditioned on `o_t` | policy |
//! | `temporal-recon` | the same on `[a_{t-1}[0..k], x_t^b[0..h-k]]`, conditioned on `o_{t-1}` | policy |
//! | `elapsed-time` | 1 (a control: the cumulative score is the episode's length so far) | nothing |
//! | `embedding-mahalanobis` | `sqrt((e_t - mu)^T (Sigma + r I)^-1 (e_t - mu))` of the policy's observation embedding `e_t`; `mu`, `Sigma` fitted on the calibration episodes (leave-one-episode-out while calibrating) | policy |
//!
//! The joined temporal chunk is time-aligned under any executed-index convention: with a stride of `k`
//! environment steps between inference steps, index `j >= k` of the previous step's chunk and index
//! `j - k` of the current one are the same time. The model-based scores use the first `S`
//! ([`ScoreConfig::model_samples`]) chunks of each batch, to bound their cost (each costs forward passes of
//! the policy's network); their noise is seeded per (config seed, episode, step).

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use vigil_core::{ChunkBatch, DiffusionScoring, rng::derive_seed};

use crate::rollouts::RolloutEpisode;
use crate::{Calibration, MonitorError, QuantileRule, Result, StacConfig, StacScorer, Statistic};

/// A score function (its CLI name in kebab case).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ScoreKind {
    /// STAC, RBF MMD.
    StacMmd,
    /// STAC, forward KL (KDE).
    StacFkl,
    /// STAC, reverse KL (KDE).
    StacRkl,
    /// Variance of the sampled chunks.
    OutputVariance,
    /// Executed chunk against the nearest current sample.
    TemporalMin,
    /// The policy's training loss on its own samples.
    DdpmLoss,
    /// The training loss on joined previous/current chunks.
    TemporalDdpmLoss,
    /// Diffusion reconstruction error.
    Recon,
    /// Reconstruction error of joined previous/current chunks.
    TemporalRecon,
    /// Mahalanobis distance of the observation embedding.
    EmbeddingMahalanobis,
    /// 1 per inference step: the cumulative score is the elapsed time. A control, not a detector: it
    /// measures how much of a detector's accuracy episode length alone explains (failed PushT episodes
    /// run to the step limit, successful ones stop early).
    ElapsedTime,
}

impl ScoreKind {
    /// Every score function, STAC first.
    pub const ALL: [Self; 11] = [
        Self::StacMmd,
        Self::StacFkl,
        Self::StacRkl,
        Self::OutputVariance,
        Self::TemporalMin,
        Self::DdpmLoss,
        Self::TemporalDdpmLoss,
        Self::Recon,
        Self::TemporalRecon,
        Self::EmbeddingMahalanobis,
        Self::ElapsedTime,
    ];

    /// The CLI name, e.g. `stac-mmd`.
    pub fn name(self) -> &'static str {
        match self {
            Self::StacMmd => "stac-mmd",
            Self::StacFkl => "stac-fkl",
            Self::StacRkl => "stac-rkl",
            Self::OutputVariance => "output-variance",
            Self::TemporalMin => "temporal-min",
            Self::DdpmLoss => "ddpm-loss",
            Self::TemporalDdpmLoss => "temporal-ddpm-loss",
            Self::Recon => "recon",
            Self::TemporalRecon => "temporal-recon",
            Self::EmbeddingMahalanobis => "embedding-mahalanobis",
            Self::ElapsedTime => "elapsed-time",
        }
    }

    /// Parses a CLI name.
    ///
    /// # Errors
    /// [`MonitorError::UnknownScore`] listing the known names.
    pub fn from_name(name: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == name)
            .ok_or_else(|| MonitorError::UnknownScore {
                name: name.to_owned(),
                known: Self::ALL.map(Self::name).join(", "),
            })
    }

    /// Whether it needs the policy ([`DiffusionScoring`]).
    pub fn needs_policy(self) -> bool {
        matches!(
            self,
            Self::DdpmLoss
                | Self::TemporalDdpmLoss
                | Self::Recon
                | Self::TemporalRecon
                | Self::EmbeddingMahalanobis
        )
    }

    /// The STAC statistic, for the three STAC kinds (default bandwidths).
    pub fn statistic(self) -> Option<Statistic> {
        match self {
            Self::StacMmd | Self::StacFkl | Self::StacRkl => Statistic::from_name(self.name()).ok(),
            _ => None,
        }
    }
}

impl std::fmt::Display for ScoreKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Settings of a score function. Shapes (`h`, `k`, `A`) come from the rollouts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScoreConfig {
    /// The score function (default `stac-mmd`).
    pub kind: ScoreKind,
    /// STAC statistic with its bandwidth (default: the kind's, e.g. MMD with the median heuristic).
    pub statistic: Option<Statistic>,
    /// Action dimensions to keep (`None`: all).
    pub dims: Option<Vec<usize>>,
    /// Sampled chunks per step that the model-based scores use, `S` (default 32).
    pub model_samples: usize,
    /// Random diffusion timesteps per chunk of the DDPM-loss scores (default 10, as the reference).
    pub ddpm_draws: usize,
    /// Noising depths of the reconstruction scores (default 5, 10, 25, 50, as the reference).
    pub recon_depths: Vec<usize>,
    /// Ridge of the embedding covariance, relative to its mean variance (default 1e-6): the
    /// low-dimensional policy's embedding is its normalised keypoint window, whose covariance is
    /// rank-deficient (rigid-body keypoints), so the reference's absolute 1e-12 would divide by noise.
    pub ridge: f64,
    /// Seed of the model-based scores' noise (default 0).
    pub seed: u64,
    /// Use only the first this many sampled chunks of each step (default: all `B`), e.g. to ablate the
    /// batch size on one recording (the chunks of a step are independent draws).
    pub batch_limit: Option<usize>,
    /// Only the first this many inference steps of an episode count (default: all): a
    /// horizon-limited evaluation. On PushT, failed episodes run to the step limit while successes stop
    /// early, so any cumulative score (even elapsed time) separates them by length; cutting every
    /// episode, calibration episodes included, at a horizon that many successes outlive leaves only the
    /// score's rate to tell them apart.
    pub horizon: Option<usize>,
}

impl Default for ScoreConfig {
    fn default() -> Self {
        Self {
            kind: ScoreKind::StacMmd,
            statistic: None,
            dims: None,
            model_samples: 32,
            ddpm_draws: 10,
            recon_depths: vec![5, 10, 25, 50],
            ridge: 1e-6,
            seed: 0,
            batch_limit: None,
            horizon: None,
        }
    }
}

impl ScoreConfig {
    /// The default config of `kind`.
    pub fn of(kind: ScoreKind) -> Self {
        Self {
            kind,
            ..Self::default()
        }
    }

    fn stac_config(&self, ep: &RolloutEpisode) -> Result<StacConfig> {
        let statistic = self
            .statistic
            .or_else(|| self.kind.statistic())
            .unwrap_or_default();
        let config = StacConfig {
            horizon: ep.horizon,
            execution_horizon: ep.execution_horizon,
            action_dim: ep.action_dim,
            dims: self.dims.clone(),
            statistic,
        };
        config.validate()?;
        Ok(config)
    }
}

/// The fitted Gaussian of the embedding baseline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Gaussian {
    /// Mean, `[d]`.
    pub mean: Vec<f64>,
    /// `(Sigma + r I)^-1`, `[d, d]` row-major.
    pub precision: Vec<f64>,
}

impl Gaussian {
    /// Fits mean and covariance (`ddof = 1`) to the rows of `points` (`[n, d]`), adds
    /// `ridge * mean variance` to the diagonal and inverts it (Cholesky).
    ///
    /// # Errors
    /// [`MonitorError::Empty`] with fewer than two points; [`MonitorError::InvalidConfig`] when the
    /// regularised covariance is still not positive definite.
    pub fn fit(points: &[f64], d: usize, ridge: f64) -> Result<Self> {
        let n = points.len().checked_div(d).unwrap_or(0);
        if n < 2 {
            return Err(MonitorError::Empty {
                what: "embedding points (need two or more)",
            });
        }
        let mut mean = vec![0.0; d];
        for row in points.chunks_exact(d) {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += v / n as f64;
            }
        }
        let mut cov = vec![0.0; d * d];
        for row in points.chunks_exact(d) {
            for i in 0..d {
                let di = row[i] - mean[i];
                for j in i..d {
                    cov[i * d + j] += di * (row[j] - mean[j]);
                }
            }
        }
        for i in 0..d {
            for j in i..d {
                let v = cov[i * d + j] / (n - 1) as f64;
                cov[i * d + j] = v;
                cov[j * d + i] = v;
            }
        }
        let mean_var = (0..d).map(|i| cov[i * d + i]).sum::<f64>() / d as f64;
        let r = ridge * mean_var.max(f64::MIN_POSITIVE);
        for i in 0..d {
            cov[i * d + i] += r;
        }
        let precision =
            crate::linalg::spd_inverse(&cov, d).ok_or_else(|| MonitorError::InvalidConfig {
                field: "ridge",
                value: ridge.to_string(),
                reason: "the regularised embedding covariance is not positive definite".into(),
            })?;
        Ok(Self { mean, precision })
    }

    /// `sqrt((x - mu)^T P (x - mu))`.
    pub fn distance(&self, x: &[f64]) -> f64 {
        let d = self.mean.len();
        let diff: Vec<f64> = x.iter().zip(&self.mean).map(|(x, m)| x - m).collect();
        let mut q = 0.0;
        for i in 0..d {
            q += diff[i] * crate::linalg::dot(&self.precision[i * d..(i + 1) * d], &diff);
        }
        q.max(0.0).sqrt()
    }
}

/// What a calibration file stores for a score function beside its threshold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FittedScore {
    /// The score function's settings.
    pub score: ScoreConfig,
    /// The STAC config resolved from the calibration rollouts (STAC kinds only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stac: Option<StacConfig>,
    /// The embedding Gaussian fitted on all calibration episodes (embedding baseline only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gaussian: Option<Gaussian>,
    /// Sampled chunks per step `B` the calibration used: STAC's statistics depend on it (the biased MMD
    /// grows as `B` shrinks), so a runtime detector must sample as many.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub batch: Option<usize>,
}

/// Scores recorded episodes with one score function.
pub struct Scorer<'a> {
    fitted: FittedScore,
    policy: Option<&'a dyn DiffusionScoring>,
}

impl std::fmt::Debug for Scorer<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Scorer")
            .field("fitted", &self.fitted)
            .field("policy", &self.policy.is_some())
            .finish()
    }
}

impl<'a> Scorer<'a> {
    /// A scorer for `config`; the embedding baseline needs [`Scorer::fit_gaussian`] first.
    ///
    /// # Errors
    /// [`MonitorError::NeedsPolicy`] when the score needs the policy and `policy` is `None`.
    pub fn new(config: ScoreConfig, policy: Option<&'a dyn DiffusionScoring>) -> Result<Self> {
        if config.kind.needs_policy() && policy.is_none() {
            return Err(MonitorError::NeedsPolicy {
                score: config.kind.name().to_owned(),
            });
        }
        Ok(Self {
            fitted: FittedScore {
                score: config,
                stac: None,
                gaussian: None,
                batch: None,
            },
            policy,
        })
    }

    /// The scorer a calibration file describes.
    ///
    /// # Errors
    /// [`MonitorError::ConfigMismatch`] when the file's config is not a [`FittedScore`];
    /// [`MonitorError::NeedsPolicy`].
    pub fn from_calibration(
        calibration: &Calibration,
        policy: Option<&'a dyn DiffusionScoring>,
    ) -> Result<Self> {
        let fitted: FittedScore =
            serde_json::from_value(calibration.config.clone()).map_err(|source| {
                MonitorError::ConfigMismatch {
                    expected: "FittedScore",
                    source,
                }
            })?;
        let mut scorer = Self::new(fitted.score.clone(), policy)?;
        scorer.fitted = fitted;
        Ok(scorer)
    }

    /// The settings and fitted state.
    pub fn fitted(&self) -> &FittedScore {
        &self.fitted
    }

    /// The score function.
    pub fn kind(&self) -> ScoreKind {
        self.fitted.score.kind
    }

    fn policy(&self) -> Result<&'a dyn DiffusionScoring> {
        self.policy.ok_or_else(|| MonitorError::NeedsPolicy {
            score: self.kind().name().to_owned(),
        })
    }

    fn embeddings(&self, ep: &RolloutEpisode) -> Result<Vec<f64>> {
        let policy = self.policy()?;
        let mut out = Vec::new();
        for t in 0..ep.steps() {
            let e = policy
                .observation_embedding(ep.window(t))
                .map_err(|source| self.model_error(ep, t, source))?;
            out.extend(e.iter().map(|v| f64::from(*v)));
        }
        Ok(out)
    }

    fn model_error(
        &self,
        ep: &RolloutEpisode,
        t: usize,
        source: vigil_core::BoxError,
    ) -> MonitorError {
        MonitorError::Model {
            score: self.kind().name().to_owned(),
            episode: ep.index,
            step: t,
            source,
        }
    }

    /// Fits the embedding Gaussian on every step of `episodes` (embedding baseline; a no-op otherwise).
    ///
    /// # Errors
    /// Policy errors; [`Gaussian::fit`]'s.
    pub fn fit_gaussian(&mut self, episodes: &[&RolloutEpisode]) -> Result<()> {
        if self.kind() != ScoreKind::EmbeddingMahalanobis {
            return Ok(());
        }
        let mut points = Vec::new();
        let mut d = 0;
        for ep in episodes {
            let e = self.embeddings(ep)?;
            d = e.len() / ep.steps().max(1);
            points.extend(e);
        }
        self.fitted.gaussian = Some(Gaussian::fit(&points, d, self.fitted.score.ridge)?);
        Ok(())
    }

    /// The per-step scores of an episode, `[T]` (`None` where undefined).
    ///
    /// # Errors
    /// Shape errors, policy errors, or a missing fit of the embedding baseline.
    #[allow(clippy::needless_range_loop)] // `t` indexes the episode's steps and the output alike
    pub fn step_scores(&self, ep: &RolloutEpisode) -> Result<Vec<Option<f64>>> {
        let t_len = ep.steps();
        let cfg = &self.fitted.score;
        let (h, a, k) = (ep.horizon, ep.action_dim, ep.execution_horizon);
        let dims: Vec<usize> = cfg.dims.clone().unwrap_or_else(|| (0..a).collect());
        let mut out = vec![None; t_len];
        let nb = cfg.batch_limit.map_or(ep.batch, |l| l.clamp(1, ep.batch));
        let samples = |t: usize| &ep.samples(t)[..nb * h * a];
        match cfg.kind {
            ScoreKind::StacMmd | ScoreKind::StacFkl | ScoreKind::StacRkl => {
                let mut scorer = StacScorer::new(cfg.stac_config(ep)?)?;
                for t in 1..t_len {
                    out[t] = Some(scorer.distance(samples(t - 1), nb, samples(t), nb)?);
                }
            }
            ScoreKind::OutputVariance => {
                let n = nb as f64;
                for (t, slot) in out.iter_mut().enumerate() {
                    let s = samples(t);
                    let mut total = 0.0;
                    for i in 0..h {
                        for &d in &dims {
                            let (mut sum, mut sq) = (0.0, 0.0);
                            for b in 0..nb {
                                let v = f64::from(s[(b * h + i) * a + d]);
                                sum += v;
                                sq += v * v;
                            }
                            let mean = sum / n;
                            total += (sq / n - mean * mean).max(0.0);
                        }
                    }
                    *slot = Some(total / (h * dims.len()) as f64);
                }
            }
            ScoreKind::TemporalMin => {
                for t in 1..t_len {
                    let prev = ep.chunk(t - 1);
                    let s = samples(t);
                    let mut best = f64::INFINITY;
                    for b in 0..nb {
                        let mut sq = 0.0;
                        for i in 0..h - k {
                            for &d in &dims {
                                let diff = f64::from(prev[(k + i) * a + d])
                                    - f64::from(s[(b * h + i) * a + d]);
                                sq += diff * diff;
                            }
                        }
                        best = best.min(sq);
                    }
                    out[t] = Some(best.sqrt());
                }
            }
            ScoreKind::DdpmLoss
            | ScoreKind::TemporalDdpmLoss
            | ScoreKind::Recon
            | ScoreKind::TemporalRecon => {
                let policy = self.policy()?;
                let temporal = matches!(
                    cfg.kind,
                    ScoreKind::TemporalDdpmLoss | ScoreKind::TemporalRecon
                );
                let s_count = cfg.model_samples.clamp(1, nb);
                let per = h * a;
                let episode_seed = derive_seed(cfg.seed, ep.seed.unwrap_or(ep.index as u64));
                for t in usize::from(temporal)..t_len {
                    let s = &ep.samples(t)[..s_count * per];
                    let (chunks, window) = if temporal {
                        let prev = ep.chunk(t - 1);
                        let mut joined = Vec::with_capacity(s_count * per);
                        for b in 0..s_count {
                            joined.extend_from_slice(&prev[..k * a]);
                            joined.extend_from_slice(&s[b * per..b * per + (h - k) * a]);
                        }
                        (joined, ep.window(t - 1))
                    } else {
                        (s.to_vec(), ep.window(t))
                    };
                    let batch = ChunkBatch::new(chunks, s_count, h, a).map_err(|e| {
                        MonitorError::ShapeMismatch {
                            what: "model-score chunks",
                            shape: vec![s_count, h, a],
                            expected: s_count * per,
                            actual: match e {
                                vigil_core::Error::ShapeMismatch { actual, .. } => actual,
                                _ => 0,
                            },
                        }
                    })?;
                    let seed = derive_seed(episode_seed, t as u64);
                    let value =
                        if matches!(cfg.kind, ScoreKind::DdpmLoss | ScoreKind::TemporalDdpmLoss) {
                            let losses = policy
                                .ddpm_loss(window, &batch, cfg.ddpm_draws.max(1), seed)
                                .map_err(|e| self.model_error(ep, t, e))?;
                            mean_f32(&losses)
                        } else {
                            let mut sum = 0.0;
                            for (i, &depth) in cfg.recon_depths.iter().enumerate() {
                                let errors = policy
                                    .reconstruction_error(
                                        window,
                                        &batch,
                                        depth,
                                        derive_seed(seed, i as u64),
                                    )
                                    .map_err(|e| self.model_error(ep, t, e))?;
                                sum += mean_f32(&errors);
                            }
                            sum / cfg.recon_depths.len().max(1) as f64
                        };
                    out[t] = Some(value);
                }
            }
            ScoreKind::ElapsedTime => out.fill(Some(1.0)),
            ScoreKind::EmbeddingMahalanobis => {
                let g = self.fitted.gaussian.as_ref().ok_or(MonitorError::Empty {
                    what: "embedding Gaussian (calibrate first)",
                })?;
                let e = self.embeddings(ep)?;
                let d = g.mean.len();
                for (t, slot) in out.iter_mut().enumerate() {
                    *slot = Some(g.distance(&e[t * d..(t + 1) * d]));
                }
            }
        }
        Ok(out)
    }

    /// The cumulative score of an episode at each inference step, `[T]` (cut at
    /// [`ScoreConfig::horizon`]).
    ///
    /// # Errors
    /// As [`Scorer::step_scores`].
    pub fn cumulative(&self, ep: &RolloutEpisode) -> Result<Vec<f64>> {
        Ok(running_sum(&self.counted_scores(ep)?))
    }

    /// [`Scorer::step_scores`] of the steps that count: the first [`ScoreConfig::horizon`] ones.
    ///
    /// # Errors
    /// As [`Scorer::step_scores`].
    pub fn counted_scores(&self, ep: &RolloutEpisode) -> Result<Vec<Option<f64>>> {
        let mut steps = self.step_scores(ep)?;
        if let Some(t) = self.fitted.score.horizon {
            steps.truncate(t.max(1));
        }
        Ok(steps)
    }

    /// Cumulative scores of many episodes, in parallel.
    ///
    /// # Errors
    /// The first episode's error.
    pub fn cumulative_all(&self, episodes: &[&RolloutEpisode]) -> Result<Vec<Vec<f64>>> {
        episodes.par_iter().map(|ep| self.cumulative(ep)).collect()
    }

    /// Calibrates on successful episodes: the threshold from their final cumulative scores. The
    /// embedding baseline fits its Gaussian on all of them and scores each calibration episode with a
    /// Gaussian fitted on the others (leave-one-episode-out), so that calibration scores are not
    /// optimistic.
    ///
    /// # Errors
    /// [`MonitorError::Empty`] without episodes; the scores' and the quantile's errors.
    pub fn calibrate(
        mut self,
        episodes: &[&RolloutEpisode],
        delta: f64,
        rule: QuantileRule,
    ) -> Result<Calibration> {
        let first = episodes.first().ok_or(MonitorError::Empty {
            what: "calibration episodes",
        })?;
        if self.kind().statistic().is_some() {
            self.fitted.stac = Some(self.fitted.score.stac_config(first)?);
        }
        self.fitted.batch = Some(
            self.fitted
                .score
                .batch_limit
                .map_or(first.batch, |l| l.clamp(1, first.batch)),
        );
        let finals: Vec<f64> = if self.kind() == ScoreKind::EmbeddingMahalanobis {
            (0..episodes.len())
                .into_par_iter()
                .map(|i| {
                    let others: Vec<&RolloutEpisode> = episodes
                        .iter()
                        .enumerate()
                        .filter(|(j, _)| *j != i)
                        .map(|(_, e)| *e)
                        .collect();
                    let mut held_out = Scorer::new(self.fitted.score.clone(), self.policy)?;
                    held_out.fit_gaussian(&others)?;
                    Ok(held_out
                        .cumulative(episodes[i])?
                        .last()
                        .copied()
                        .unwrap_or(0.0))
                })
                .collect::<Result<_>>()?
        } else {
            self.cumulative_all(episodes)?
                .iter()
                .map(|c| c.last().copied().unwrap_or(0.0))
                .collect()
        };
        self.fit_gaussian(episodes)?;
        let config =
            serde_json::to_value(&self.fitted).map_err(|source| MonitorError::ConfigMismatch {
                expected: "FittedScore",
                source,
            })?;
        Calibration::from_scores(self.kind().name(), config, finals, delta, rule)
    }
}

fn mean_f32(values: &[f32]) -> f64 {
    values.iter().map(|v| f64::from(*v)).sum::<f64>() / values.len().max(1) as f64
}

/// The running sum of per-step scores (`None` counts as 0).
pub fn running_sum(scores: &[Option<f64>]) -> Vec<f64> {
    let mut sum = 0.0;
    scores
        .iter()
        .map(|s| {
            sum += s.unwrap_or(0.0);
            sum
        })
        .collect()
}
