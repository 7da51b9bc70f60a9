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
//! | `rnd` | `mean_j (g(x_t)_j - f(x_t)_j)^2`, `x_t = [o_t, a_t]` standardised, `f` a random network, `g` trained to match it on the calibration steps (FAIL-Detect's random network distillation; leave-one-episode-out while calibrating; [`rnd`]) | window, chunk |
//!
//! The joined temporal chunk is time-aligned under any executed-index convention: with a stride of `k`
//! environment steps between inference steps, index `j >= k` of the previous step's chunk and index
//! `j - k` of the current one are the same time. The model-based scores use the first `S`
//! ([`ScoreConfig::model_samples`]) chunks of each batch, to bound their cost (each costs forward passes of
//! the policy's network); their noise is seeded per (config seed, episode, step).
//!
//! # Scores are plug-ins
//! Each score is a [`StepScore`]: its name, the recorded columns it reads, its per-step value over a
//! [`RolloutEpisode`], whether it is nonnegative, the episode statistic its calibration thresholds and
//! its report group. A [`ScoreRegistry`] holds them by name; [`ScoreRegistry::builtin`] registers the
//! scores above (each [`ScoreKind`] is one registration), and [`ScoreRegistry::register`] adds one
//! from outside the crate (`examples/endpoint_spread.rs`). [`Scorer`] scores, calibrates and reloads any
//! registered score the same way; a registered score's calibration file names it in
//! [`ScoreConfig::name`] with `kind = "custom"`.

mod builtin;
pub mod registry;
pub mod rnd;

use std::sync::Arc;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use vigil_core::DiffusionScoring;

pub use registry::{EpisodeStatistic, ScoreContext, ScoreGroup, ScoreRegistry, StepScore};

use crate::rollouts::RolloutEpisode;
use crate::{
    Calibration, CalibrationOptions, MonitorError, QuantileRule, Result, StacConfig, Statistic,
};

/// A built-in score function (its CLI name in kebab case), or [`ScoreKind::Custom`] for one registered
/// from outside the crate.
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
    /// Random network distillation over the observation window and executed chunk (FAIL-Detect).
    Rnd,
    /// 1 per inference step: the cumulative score is the elapsed time. A control, not a detector: it
    /// measures how much of a detector's accuracy episode length alone explains (failed PushT episodes
    /// run to the step limit, successful ones stop early).
    ElapsedTime,
    /// A score registered from outside this crate ([`ScoreRegistry::register`]); its name is
    /// [`ScoreConfig::name`]. Not in [`ScoreKind::ALL`].
    Custom,
}

impl ScoreKind {
    /// Every built-in score function, STAC first.
    pub const ALL: [Self; 12] = [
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
        Self::Rnd,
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
            Self::Rnd => "rnd",
            Self::ElapsedTime => "elapsed-time",
            Self::Custom => "custom",
        }
    }

    /// Parses the CLI name of a built-in score.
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

    /// The built-in score's registration: how it is computed ([`StepScore`]); `None` for
    /// [`ScoreKind::Custom`].
    pub fn step_score(self) -> Option<Arc<dyn StepScore>> {
        builtin::score(self)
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
    /// The name of a registered score when `kind` is [`ScoreKind::Custom`] (not written otherwise).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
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
            name: None,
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

    /// The default config of the registered score `name` ([`ScoreKind::Custom`]).
    pub fn custom(name: impl Into<String>) -> Self {
        Self {
            kind: ScoreKind::Custom,
            name: Some(name.into()),
            ..Self::default()
        }
    }

    /// The name of the score this config selects: the built-in kind's, or [`ScoreConfig::name`] for a
    /// custom one (`None` when a custom config has no name).
    pub fn score_name(&self) -> Option<&str> {
        match self.kind {
            ScoreKind::Custom => self.name.as_deref(),
            kind => Some(kind.name()),
        }
    }

    /// The number of sampled chunks per step a score uses on `ep`: [`ScoreConfig::batch_limit`] clamped
    /// to `1..=B`, or all `B`.
    pub fn batch(&self, ep: &RolloutEpisode) -> usize {
        self.batch_limit.map_or(ep.batch, |l| l.clamp(1, ep.batch))
    }

    pub(crate) fn stac_config(&self, ep: &RolloutEpisode) -> Result<StacConfig> {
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
    /// A registered score's own fitted state ([`StepScore::fit`]); the built-in scores use the fields
    /// above and leave it out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state: Option<serde_json::Value>,
}

impl FittedScore {
    /// Settings with nothing fitted yet.
    pub fn unfitted(score: ScoreConfig) -> Self {
        Self {
            score,
            stac: None,
            gaussian: None,
            batch: None,
            state: None,
        }
    }
}

/// Scores recorded episodes with one registered score function ([`StepScore`]).
pub struct Scorer<'a> {
    score: Arc<dyn StepScore>,
    fitted: FittedScore,
    policy: Option<&'a dyn DiffusionScoring>,
}

impl std::fmt::Debug for Scorer<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Scorer")
            .field("score", &self.score.name())
            .field("fitted", &self.fitted)
            .field("policy", &self.policy.is_some())
            .finish()
    }
}

impl<'a> Scorer<'a> {
    /// A scorer for a built-in score's `config`; the embedding baseline needs [`Scorer::fit_gaussian`]
    /// first. [`ScoreRegistry::scorer`] also knows registered scores.
    ///
    /// # Errors
    /// [`MonitorError::NeedsPolicy`] when the score needs the policy and `policy` is `None`;
    /// [`MonitorError::UnknownScore`] for a [`ScoreKind::Custom`] config.
    pub fn new(config: ScoreConfig, policy: Option<&'a dyn DiffusionScoring>) -> Result<Self> {
        ScoreRegistry::builtin().scorer(config, policy)
    }

    /// A scorer computing `score` with `config`'s settings (`config` names `score`: its kind, or
    /// [`ScoreKind::Custom`] with its name).
    ///
    /// # Errors
    /// [`MonitorError::InvalidConfig`] when `config` names another score; [`MonitorError::NeedsPolicy`]
    /// when the score needs the policy and `policy` is `None`.
    pub fn with_score(
        score: Arc<dyn StepScore>,
        config: ScoreConfig,
        policy: Option<&'a dyn DiffusionScoring>,
    ) -> Result<Self> {
        Self::fitted_with(score, FittedScore::unfitted(config), policy)
    }

    fn fitted_with(
        score: Arc<dyn StepScore>,
        fitted: FittedScore,
        policy: Option<&'a dyn DiffusionScoring>,
    ) -> Result<Self> {
        if fitted.score.score_name() != Some(score.name()) {
            return Err(MonitorError::InvalidConfig {
                field: "kind",
                value: format!("{:?}", fitted.score.score_name()),
                reason: format!("the config of score {} names another score", score.name()),
            });
        }
        if score.needs_policy() && policy.is_none() {
            return Err(MonitorError::NeedsPolicy {
                score: score.name().to_owned(),
            });
        }
        Ok(Self {
            score,
            fitted,
            policy,
        })
    }

    /// The scorer a calibration file of a built-in score describes ([`ScoreRegistry::from_calibration`]
    /// for registered ones).
    ///
    /// # Errors
    /// [`MonitorError::ConfigMismatch`] when the file's config is not a [`FittedScore`];
    /// [`MonitorError::NeedsPolicy`].
    pub fn from_calibration(
        calibration: &Calibration,
        policy: Option<&'a dyn DiffusionScoring>,
    ) -> Result<Self> {
        ScoreRegistry::builtin().from_calibration(calibration, policy)
    }

    /// The settings and fitted state.
    pub fn fitted(&self) -> &FittedScore {
        &self.fitted
    }

    /// The score function's kind ([`ScoreKind::Custom`] for a registered one; [`Scorer::name`] names it).
    pub fn kind(&self) -> ScoreKind {
        self.fitted.score.kind
    }

    /// The score's name, e.g. `stac-mmd`.
    pub fn name(&self) -> &str {
        self.score.name()
    }

    /// The score's registration.
    pub fn score(&self) -> &Arc<dyn StepScore> {
        &self.score
    }

    /// What the score sees while scoring.
    pub fn context(&self) -> ScoreContext<'_> {
        ScoreContext::new(self.score.name(), &self.fitted, self.policy)
    }

    /// Fits the score on `episodes` ([`StepScore::fit`]: the embedding Gaussian, the resolved STAC
    /// config; a no-op for most scores).
    ///
    /// # Errors
    /// The score's fitting errors.
    pub fn fit(&mut self, episodes: &[&RolloutEpisode]) -> Result<()> {
        self.score.fit(&mut self.fitted, episodes, self.policy)
    }

    /// Fits the embedding Gaussian on every step of `episodes` (embedding baseline; a no-op otherwise).
    ///
    /// # Errors
    /// Policy errors; [`Gaussian::fit`]'s.
    pub fn fit_gaussian(&mut self, episodes: &[&RolloutEpisode]) -> Result<()> {
        if self.kind() != ScoreKind::EmbeddingMahalanobis {
            return Ok(());
        }
        self.fit(episodes)
    }

    /// The per-step scores of an episode, `[T]` (`None` where undefined).
    ///
    /// # Errors
    /// [`MonitorError::InvalidRollouts`] when the episode lacks a column the score reads
    /// ([`StepScore::columns`]) or the score returns a value count other than `T`; shape errors, policy
    /// errors, or a missing fit of the embedding baseline.
    pub fn step_scores(&self, ep: &RolloutEpisode) -> Result<Vec<Option<f64>>> {
        let _span = tracing::debug_span!(
            "score_episode",
            score = self.name(),
            episode = ep.index,
            steps = ep.steps()
        )
        .entered();
        let invalid = |field: String, reason: String| MonitorError::InvalidRollouts {
            path: ep.dataset.clone(),
            field: format!("episode {}: {field}", ep.index),
            reason,
        };
        if let Some(column) = self.score.columns().iter().find(|c| !ep.has_column(c)) {
            return Err(invalid(
                (*column).to_owned(),
                format!("score {} reads this column", self.name()),
            ));
        }
        let started = std::time::Instant::now();
        let out = self.score.step_scores(ep, &self.context())?;
        // Inside the span: `RUST_LOG=debug` prints the score, episode and time of each episode.
        tracing::debug!(elapsed_secs = started.elapsed().as_secs_f64(), "scored");
        if out.len() != ep.steps() {
            return Err(invalid(
                "inference steps".to_owned(),
                format!(
                    "score {} gave {} values for {} steps",
                    self.name(),
                    out.len(),
                    ep.steps()
                ),
            ));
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

    /// Calibrates on successful episodes at level `delta` with quantile rule `rule`: a constant
    /// threshold on the score's [`StepScore::calibration_statistic`] (the maximum of the cumulative
    /// score unless the score says otherwise). [`Scorer::calibrate_with`] takes every option.
    ///
    /// # Errors
    /// As [`Scorer::calibrate_with`].
    pub fn calibrate(
        self,
        episodes: &[&RolloutEpisode],
        delta: f64,
        rule: QuantileRule,
    ) -> Result<Calibration> {
        let options = CalibrationOptions {
            statistic: self.score.calibration_statistic(),
            ..CalibrationOptions::new(delta, rule)
        };
        self.calibrate_with(episodes, &options)
    }

    /// Calibrates on successful episodes under `options` ([`Calibration::from_series`] over their
    /// cumulative series). A score fitted on the calibration episodes (the embedding baseline) is
    /// fitted on all of them and scores each calibration episode with a fit on the others
    /// (leave-one-episode-out), so that calibration scores are not optimistic.
    ///
    /// # Errors
    /// [`MonitorError::Empty`] without episodes; the scores' and the quantile's errors.
    pub fn calibrate_with(
        mut self,
        episodes: &[&RolloutEpisode],
        options: &CalibrationOptions,
    ) -> Result<Calibration> {
        let first = episodes.first().ok_or(MonitorError::Empty {
            what: "calibration episodes",
        })?;
        self.fitted.batch = Some(self.fitted.score.batch(first));
        let series: Vec<Vec<f64>> = if self.score.fits_on_calibration() {
            let series = (0..episodes.len())
                .into_par_iter()
                .map(|i| {
                    let others: Vec<&RolloutEpisode> = episodes
                        .iter()
                        .enumerate()
                        .filter(|(j, _)| *j != i)
                        .map(|(_, e)| *e)
                        .collect();
                    let mut held_out = Scorer::with_score(
                        Arc::clone(&self.score),
                        self.fitted.score.clone(),
                        self.policy,
                    )?;
                    held_out.fit(&others)?;
                    held_out.cumulative(episodes[i])
                })
                .collect::<Result<_>>()?;
            self.fit(episodes)?;
            series
        } else {
            self.fit(episodes)?;
            self.cumulative_all(episodes)?
        };
        let config =
            serde_json::to_value(&self.fitted).map_err(|source| MonitorError::ConfigMismatch {
                expected: "FittedScore",
                source,
            })?;
        Calibration::from_series(self.name(), config, series, options)
    }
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
