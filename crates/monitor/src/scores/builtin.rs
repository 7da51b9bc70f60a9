//! The built-in scores of the module docs' table, each one [`StepScore`] registration.
#![allow(clippy::needless_range_loop)] // `t` indexes the episode's steps and the output alike

use std::sync::Arc;

use vigil_core::{ChunkBatch, DiffusionScoring, rng::derive_seed};
use vigil_data::columns::{ACTION_CHUNK, ACTION_SAMPLES, OBSERVATION_WINDOW};

use super::registry::{ScoreContext, ScoreGroup, StepScore};
use super::{FittedScore, Gaussian, ScoreKind};
use crate::rollouts::RolloutEpisode;
use crate::{MonitorError, Result, StacScorer};

/// The registration of built-in `kind` (`None` for [`ScoreKind::Custom`]).
pub(super) fn score(kind: ScoreKind) -> Option<Arc<dyn StepScore>> {
    Some(match kind {
        ScoreKind::StacMmd | ScoreKind::StacFkl | ScoreKind::StacRkl => Arc::new(Stac(kind)),
        ScoreKind::OutputVariance => Arc::new(OutputVariance),
        ScoreKind::TemporalMin => Arc::new(TemporalMin),
        ScoreKind::DdpmLoss
        | ScoreKind::TemporalDdpmLoss
        | ScoreKind::Recon
        | ScoreKind::TemporalRecon => Arc::new(ModelScore(kind)),
        ScoreKind::EmbeddingMahalanobis => Arc::new(EmbeddingMahalanobis),
        ScoreKind::Rnd => Arc::new(super::rnd::Rnd),
        ScoreKind::ElapsedTime => Arc::new(ElapsedTime),
        ScoreKind::Custom => return None,
    })
}

/// `stac-mmd`, `stac-fkl`, `stac-rkl`: the STAC distance of consecutive batches.
struct Stac(ScoreKind);

impl StepScore for Stac {
    fn name(&self) -> &str {
        self.0.name()
    }

    fn columns(&self) -> &[&'static str] {
        &[ACTION_SAMPLES]
    }

    fn group(&self) -> ScoreGroup {
        ScoreGroup::Stac
    }

    /// MMD is nonnegative; the KDE-KL estimates are in-sample and can be slightly negative.
    fn nonnegative(&self) -> bool {
        self.0 == ScoreKind::StacMmd
    }

    fn step_scores(&self, ep: &RolloutEpisode, ctx: &ScoreContext<'_>) -> Result<Vec<Option<f64>>> {
        let nb = ctx.batch(ep);
        let mut out = vec![None; ep.steps()];
        let mut scorer = StacScorer::new(ctx.config().stac_config(ep)?)?;
        for t in 1..ep.steps() {
            out[t] = Some(scorer.distance(ctx.samples(ep, t - 1), nb, ctx.samples(ep, t), nb)?);
        }
        Ok(out)
    }

    fn step_score(
        &self,
        ep: &RolloutEpisode,
        t: usize,
        ctx: &ScoreContext<'_>,
    ) -> Result<Option<f64>> {
        if t == 0 {
            return Ok(None);
        }
        let nb = ctx.batch(ep);
        let mut scorer = StacScorer::new(ctx.config().stac_config(ep)?)?;
        Ok(Some(scorer.distance(
            ctx.samples(ep, t - 1),
            nb,
            ctx.samples(ep, t),
            nb,
        )?))
    }

    /// Resolves the STAC config from the first calibration episode's shapes: the streaming detector
    /// runs from it.
    fn fit(
        &self,
        fitted: &mut FittedScore,
        episodes: &[&RolloutEpisode],
        _policy: Option<&dyn DiffusionScoring>,
    ) -> Result<()> {
        if let Some(first) = episodes.first() {
            fitted.stac = Some(fitted.score.stac_config(first)?);
        }
        Ok(())
    }
}

/// `output-variance`: the variance of the sampled chunks.
struct OutputVariance;

impl StepScore for OutputVariance {
    fn name(&self) -> &str {
        ScoreKind::OutputVariance.name()
    }

    fn columns(&self) -> &[&'static str] {
        &[ACTION_SAMPLES]
    }

    fn step_scores(&self, ep: &RolloutEpisode, ctx: &ScoreContext<'_>) -> Result<Vec<Option<f64>>> {
        let dims = ctx.dims(ep);
        Ok((0..ep.steps())
            .map(|t| Some(Self::value(ep, t, ctx, &dims)))
            .collect())
    }

    fn step_score(
        &self,
        ep: &RolloutEpisode,
        t: usize,
        ctx: &ScoreContext<'_>,
    ) -> Result<Option<f64>> {
        Ok(Some(Self::value(ep, t, ctx, &ctx.dims(ep))))
    }
}

impl OutputVariance {
    fn value(ep: &RolloutEpisode, t: usize, ctx: &ScoreContext<'_>, dims: &[usize]) -> f64 {
        let (h, a) = (ep.horizon, ep.action_dim);
        let nb = ctx.batch(ep);
        let n = nb as f64;
        let s = ctx.samples(ep, t);
        let mut total = 0.0;
        for i in 0..h {
            for &d in dims {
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
        total / (h * dims.len()) as f64
    }
}

/// `temporal-min`: the executed chunk against the nearest current sample.
struct TemporalMin;

impl StepScore for TemporalMin {
    fn name(&self) -> &str {
        ScoreKind::TemporalMin.name()
    }

    fn columns(&self) -> &[&'static str] {
        &[ACTION_CHUNK, ACTION_SAMPLES]
    }

    fn group(&self) -> ScoreGroup {
        ScoreGroup::Temporal
    }

    fn step_scores(&self, ep: &RolloutEpisode, ctx: &ScoreContext<'_>) -> Result<Vec<Option<f64>>> {
        let dims = ctx.dims(ep);
        Ok((0..ep.steps())
            .map(|t| Self::value(ep, t, ctx, &dims))
            .collect())
    }

    fn step_score(
        &self,
        ep: &RolloutEpisode,
        t: usize,
        ctx: &ScoreContext<'_>,
    ) -> Result<Option<f64>> {
        Ok(Self::value(ep, t, ctx, &ctx.dims(ep)))
    }
}

impl TemporalMin {
    fn value(ep: &RolloutEpisode, t: usize, ctx: &ScoreContext<'_>, dims: &[usize]) -> Option<f64> {
        if t == 0 {
            return None;
        }
        let (h, a, k) = (ep.horizon, ep.action_dim, ep.execution_horizon);
        let nb = ctx.batch(ep);
        let prev = ep.chunk(t - 1);
        let s = ctx.samples(ep, t);
        let mut best = f64::INFINITY;
        for b in 0..nb {
            let mut sq = 0.0;
            for i in 0..h - k {
                for &d in dims {
                    let diff = f64::from(prev[(k + i) * a + d]) - f64::from(s[(b * h + i) * a + d]);
                    sq += diff * diff;
                }
            }
            best = best.min(sq);
        }
        Some(best.sqrt())
    }
}

/// `ddpm-loss`, `temporal-ddpm-loss`, `recon`, `temporal-recon`: the policy's training loss or
/// reconstruction error on its own samples (or on joined previous/current chunks).
struct ModelScore(ScoreKind);

impl ModelScore {
    fn temporal(&self) -> bool {
        matches!(
            self.0,
            ScoreKind::TemporalDdpmLoss | ScoreKind::TemporalRecon
        )
    }
}

impl StepScore for ModelScore {
    fn name(&self) -> &str {
        self.0.name()
    }

    fn columns(&self) -> &[&'static str] {
        if self.temporal() {
            &[OBSERVATION_WINDOW, ACTION_CHUNK, ACTION_SAMPLES]
        } else {
            &[OBSERVATION_WINDOW, ACTION_SAMPLES]
        }
    }

    fn group(&self) -> ScoreGroup {
        if self.temporal() {
            ScoreGroup::Temporal
        } else {
            ScoreGroup::Baseline
        }
    }

    fn needs_policy(&self) -> bool {
        true
    }

    fn step_scores(&self, ep: &RolloutEpisode, ctx: &ScoreContext<'_>) -> Result<Vec<Option<f64>>> {
        (0..ep.steps()).map(|t| self.value(ep, t, ctx)).collect()
    }

    fn step_score(
        &self,
        ep: &RolloutEpisode,
        t: usize,
        ctx: &ScoreContext<'_>,
    ) -> Result<Option<f64>> {
        self.value(ep, t, ctx)
    }
}

impl ModelScore {
    fn value(&self, ep: &RolloutEpisode, t: usize, ctx: &ScoreContext<'_>) -> Result<Option<f64>> {
        let cfg = ctx.config();
        let policy = ctx.policy()?;
        let (h, a, k) = (ep.horizon, ep.action_dim, ep.execution_horizon);
        let temporal = self.temporal();
        if temporal && t == 0 {
            return Ok(None);
        }
        let s_count = cfg.model_samples.clamp(1, ctx.batch(ep));
        let per = h * a;
        let episode_seed = derive_seed(cfg.seed, ep.seed.unwrap_or(ep.index as u64));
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
        let batch =
            ChunkBatch::new(chunks, s_count, h, a).map_err(|e| MonitorError::ShapeMismatch {
                what: "model-score chunks",
                shape: vec![s_count, h, a],
                expected: s_count * per,
                actual: match e {
                    vigil_core::Error::ShapeMismatch { actual, .. } => actual,
                    _ => 0,
                },
            })?;
        let seed = derive_seed(episode_seed, t as u64);
        let value = if matches!(self.0, ScoreKind::DdpmLoss | ScoreKind::TemporalDdpmLoss) {
            let losses = policy
                .ddpm_loss(window, &batch, cfg.ddpm_draws.max(1), seed)
                .map_err(|e| ctx.model_error(ep, t, e))?;
            mean_f32(&losses)
        } else {
            let mut sum = 0.0;
            for (i, &depth) in cfg.recon_depths.iter().enumerate() {
                let errors = policy
                    .reconstruction_error(window, &batch, depth, derive_seed(seed, i as u64))
                    .map_err(|e| ctx.model_error(ep, t, e))?;
                sum += mean_f32(&errors);
            }
            sum / cfg.recon_depths.len().max(1) as f64
        };
        Ok(Some(value))
    }
}

/// `embedding-mahalanobis`: the Mahalanobis distance of the observation embedding to the calibration
/// episodes' Gaussian.
struct EmbeddingMahalanobis;

impl EmbeddingMahalanobis {
    fn embeddings(ep: &RolloutEpisode, ctx: &ScoreContext<'_>) -> Result<Vec<f64>> {
        let policy = ctx.policy()?;
        let mut out = Vec::new();
        for t in 0..ep.steps() {
            let e = policy
                .observation_embedding(ep.window(t))
                .map_err(|source| ctx.model_error(ep, t, source))?;
            out.extend(e.iter().map(|v| f64::from(*v)));
        }
        Ok(out)
    }
}

impl StepScore for EmbeddingMahalanobis {
    fn name(&self) -> &str {
        ScoreKind::EmbeddingMahalanobis.name()
    }

    fn columns(&self) -> &[&'static str] {
        &[OBSERVATION_WINDOW]
    }

    fn needs_policy(&self) -> bool {
        true
    }

    fn fits_on_calibration(&self) -> bool {
        true
    }

    fn step_scores(&self, ep: &RolloutEpisode, ctx: &ScoreContext<'_>) -> Result<Vec<Option<f64>>> {
        let g = ctx.fitted().gaussian.as_ref().ok_or(MonitorError::Empty {
            what: "embedding Gaussian (calibrate first)",
        })?;
        let e = Self::embeddings(ep, ctx)?;
        let d = g.mean.len();
        Ok((0..ep.steps())
            .map(|t| Some(g.distance(&e[t * d..(t + 1) * d])))
            .collect())
    }

    fn step_score(
        &self,
        ep: &RolloutEpisode,
        t: usize,
        ctx: &ScoreContext<'_>,
    ) -> Result<Option<f64>> {
        let g = ctx.fitted().gaussian.as_ref().ok_or(MonitorError::Empty {
            what: "embedding Gaussian (calibrate first)",
        })?;
        let e = ctx
            .policy()?
            .observation_embedding(ep.window(t))
            .map_err(|source| ctx.model_error(ep, t, source))?;
        let e: Vec<f64> = e.iter().map(|v| f64::from(*v)).collect();
        Ok(Some(g.distance(&e)))
    }

    /// Fits the Gaussian on every step of `episodes`.
    fn fit(
        &self,
        fitted: &mut FittedScore,
        episodes: &[&RolloutEpisode],
        policy: Option<&dyn DiffusionScoring>,
    ) -> Result<()> {
        let ctx = ScoreContext::new(self.name(), fitted, policy);
        let mut points = Vec::new();
        let mut d = 0;
        for ep in episodes {
            let e = Self::embeddings(ep, &ctx)?;
            d = e.len() / ep.steps().max(1);
            points.extend(e);
        }
        let gaussian = Gaussian::fit(&points, d, fitted.score.ridge)?;
        fitted.gaussian = Some(gaussian);
        Ok(())
    }
}

/// `elapsed-time`: 1 per inference step (a control).
struct ElapsedTime;

impl StepScore for ElapsedTime {
    fn name(&self) -> &str {
        ScoreKind::ElapsedTime.name()
    }

    fn columns(&self) -> &[&'static str] {
        &[]
    }

    fn group(&self) -> ScoreGroup {
        ScoreGroup::Control
    }

    fn step_scores(
        &self,
        ep: &RolloutEpisode,
        _ctx: &ScoreContext<'_>,
    ) -> Result<Vec<Option<f64>>> {
        Ok(vec![Some(1.0); ep.steps()])
    }

    fn step_score(
        &self,
        _ep: &RolloutEpisode,
        _t: usize,
        _ctx: &ScoreContext<'_>,
    ) -> Result<Option<f64>> {
        Ok(Some(1.0))
    }
}

fn mean_f32(values: &[f32]) -> f64 {
    values.iter().map(|v| f64::from(*v)).sum::<f64>() / values.len().max(1) as f64
}
