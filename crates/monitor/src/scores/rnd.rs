//! `rnd`: random network distillation over what the policy saw and did, FAIL-Detect's simplest learned
//! score (Xu et al., RSS 2025), fitted on the calibration policy's successful rollouts only.
//!
//! The input of inference step `t` is `x_t = [o_t, a_t]`: the observation window the policy conditioned
//! on and the executed chunk `[h, A]`, standardised per dimension with the mean and standard deviation
//! (floored at `1e-6`) of the calibration steps. A **target** network `f` with random weights (seeded, never
//! trained) and a **predictor** `g` of the same shape ([`RND_HIDDEN`] ReLU layers, [`RND_OUTPUT`]
//! outputs) are built; `g` is trained to match `f` on the calibration steps (AdamW, [`RND_STEPS`]
//! minibatches of [`RND_BATCH`] drawn with replacement, learning rate [`RND_LR`], no weight decay). The
//! step score is `s_t = mean_j (g(x_t)_j - f(x_t)_j)^2`: small on inputs like the successes', large on
//! novel ones.
//!
//! Differences from FAIL-Detect, stated: its inputs are the policy's learned observation embedding and
//! its action (here the raw window and chunk, which is what a deployed robot logs for any policy); its
//! networks are larger (our input is 72-D on PushT); and its time-varying conformal band thresholds the
//! per-step score, where this framework sums scores over the episode like every other score and offers
//! the band on the sum ([`crate::threshold`](mod@crate::threshold)). Calibration fits it leave-one-episode-out, as the
//! embedding baseline ([`super::StepScore::fits_on_calibration`]): 51 fits at `M = 50` took 6.4 s on
//! 2 cores (`vigil monitor calibrate --score rnd` on `runs/sentinel-fixed/cal-0`, 2026-12-23).

use rand::Rng as _;
use serde::{Deserialize, Serialize};
use vigil_core::DiffusionScoring;
use vigil_data::columns::{ACTION_CHUNK, OBSERVATION_WINDOW};
use vigil_nn::mlp::{Mlp, MlpCache, MlpConfig};
use vigil_nn::normalizer::StandardNormalizer;
use vigil_nn::optim::{AdamW, AdamWConfig};

use super::registry::{ScoreContext, StepScore};
use super::{FittedScore, ScoreKind};
use crate::rollouts::RolloutEpisode;
use crate::{MonitorError, Result};

/// Hidden widths of the target and predictor networks.
pub const RND_HIDDEN: [usize; 2] = [64, 64];
/// Output features of both networks.
pub const RND_OUTPUT: usize = 16;
/// Predictor training steps.
pub const RND_STEPS: usize = 500;
/// Minibatch size.
pub const RND_BATCH: usize = 256;
/// AdamW learning rate.
pub const RND_LR: f64 = 1e-3;

/// What `rnd` fits, stored in [`FittedScore::state`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RndState {
    /// Input features: the observation window's length plus `h * A`.
    pub input_dim: usize,
    /// Seed of the target network's weights.
    pub target_seed: u64,
    /// Per-dimension mean of the calibration inputs.
    pub mean: Vec<f32>,
    /// Per-dimension standard deviation, floored at `1e-6`.
    pub std: Vec<f32>,
    /// The trained predictor's parameter tensors, in the network's order.
    pub predictor: Vec<Vec<f32>>,
    /// Calibration steps it was trained on.
    pub samples: usize,
    /// The mean training loss of the last 50 minibatches.
    pub final_loss: f64,
}

/// The `rnd` registration.
pub(super) struct Rnd;

fn config(input_dim: usize) -> MlpConfig {
    MlpConfig {
        input_dim,
        hidden: RND_HIDDEN.to_vec(),
        output_dim: RND_OUTPUT,
        heads: 1,
    }
}

fn nn_error(what: &str, e: &vigil_nn::NnError) -> MonitorError {
    MonitorError::InvalidConfig {
        field: "rnd",
        value: what.to_owned(),
        reason: e.to_string(),
    }
}

/// `[steps, window_len + h * A]`: each step's window and executed chunk, checked to have `d` features
/// per step (`source` says where `d` came from: "<source> <d>" ends the error).
fn inputs(
    ep: &RolloutEpisode,
    steps: std::ops::Range<usize>,
    d: usize,
    source: &str,
) -> Result<Vec<f32>> {
    let n = steps.len();
    let mut x = Vec::with_capacity(n * (ep.window_len + ep.horizon * ep.action_dim));
    for t in steps {
        x.extend_from_slice(ep.window(t));
        x.extend_from_slice(ep.chunk(t));
    }
    if x.len() != n * d {
        return Err(MonitorError::InvalidRollouts {
            path: ep.dataset.clone(),
            field: format!("episode {}: observation window + action chunk", ep.index),
            reason: format!("{} features per step, {source} {d}", x.len() / n.max(1)),
        });
    }
    Ok(x)
}

impl Rnd {
    fn state(fitted: &FittedScore) -> Result<RndState> {
        let value = fitted.state.clone().ok_or(MonitorError::Empty {
            what: "rnd predictor (calibrate first)",
        })?;
        serde_json::from_value(value).map_err(|source| MonitorError::ConfigMismatch {
            expected: "RndState",
            source,
        })
    }

    /// The scores of `steps` of `ep`, one forward pass over them.
    fn values(
        ep: &RolloutEpisode,
        steps: std::ops::Range<usize>,
        ctx: &ScoreContext<'_>,
    ) -> Result<Vec<Option<f64>>> {
        let state = Self::state(ctx.fitted())?;
        let d = state.input_dim;
        let mut x = inputs(ep, steps.clone(), d, "the rnd calibration was fitted on")?;
        StandardNormalizer {
            mean: state.mean.clone(),
            std: state.std.clone(),
        }
        .normalize(&mut x);
        let target = Mlp::new(config(d), state.target_seed).map_err(|e| nn_error("target", &e))?;
        let mut predictor = Mlp::new(config(d), 0).map_err(|e| nn_error("predictor", &e))?;
        predictor
            .params_mut()
            .set_flat(&state.predictor)
            .map_err(|e| nn_error("predictor weights", &e))?;
        let n = steps.len();
        let f = target.forward(&x, n).map_err(|e| nn_error("target", &e))?;
        let g = predictor
            .forward(&x, n)
            .map_err(|e| nn_error("predictor", &e))?;
        Ok(f.chunks_exact(RND_OUTPUT)
            .zip(g.chunks_exact(RND_OUTPUT))
            .map(|(a, b)| {
                let sq: f64 = a
                    .iter()
                    .zip(b)
                    .map(|(u, v)| f64::from(u - v) * f64::from(u - v))
                    .sum();
                Some(sq / RND_OUTPUT as f64)
            })
            .collect())
    }
}

impl StepScore for Rnd {
    fn name(&self) -> &str {
        ScoreKind::Rnd.name()
    }

    fn columns(&self) -> &[&'static str] {
        &[OBSERVATION_WINDOW, ACTION_CHUNK]
    }

    fn fits_on_calibration(&self) -> bool {
        true
    }

    fn step_scores(&self, ep: &RolloutEpisode, ctx: &ScoreContext<'_>) -> Result<Vec<Option<f64>>> {
        Self::values(ep, 0..ep.steps(), ctx)
    }

    fn step_score(
        &self,
        ep: &RolloutEpisode,
        t: usize,
        ctx: &ScoreContext<'_>,
    ) -> Result<Option<f64>> {
        Ok(Self::values(ep, t..t + 1, ctx)?.pop().flatten())
    }

    /// Standardises the calibration steps and trains the predictor on them (seeded by the config's
    /// seed: the same episodes give the same weights).
    fn fit(
        &self,
        fitted: &mut FittedScore,
        episodes: &[&RolloutEpisode],
        _policy: Option<&dyn DiffusionScoring>,
    ) -> Result<()> {
        let Some(first) = episodes.first() else {
            return Err(MonitorError::Empty {
                what: "rnd calibration episodes",
            });
        };
        let d = first.window_len + first.horizon * first.action_dim;
        let mut x = Vec::new();
        for ep in episodes {
            x.extend(inputs(
                ep,
                0..ep.steps(),
                d,
                "the first calibration episode has",
            )?);
        }
        let n = x.len() / d;
        if n == 0 {
            return Err(MonitorError::Empty {
                what: "rnd calibration steps",
            });
        }
        let norm = StandardNormalizer::fit(&x, d);
        norm.normalize(&mut x);
        let StandardNormalizer { mean, std } = norm;
        let seed = fitted.score.seed;
        let target_seed = vigil_core::rng::derive_seed(seed, 0x52_4e_44_00);
        let target = Mlp::new(config(d), target_seed).map_err(|e| nn_error("target", &e))?;
        let y = target.forward(&x, n).map_err(|e| nn_error("target", &e))?; // [n, out]
        let mut predictor = Mlp::new(config(d), vigil_core::rng::derive_seed(seed, 0x52_4e_44_01))
            .map_err(|e| nn_error("predictor", &e))?;
        let mut opt = AdamW::new(
            AdamWConfig {
                weight_decay: 0.0,
                ..AdamWConfig::default()
            },
            predictor.params(),
        );
        let mut rng = vigil_core::rng::seeded(vigil_core::rng::derive_seed(seed, 0x52_4e_44_02));
        let mut cache = MlpCache::new();
        let (mut xb, mut yb) = (
            vec![0.0f32; RND_BATCH * d],
            vec![0.0f32; RND_BATCH * RND_OUTPUT],
        );
        let mut grad = vec![0.0f32; RND_BATCH * RND_OUTPUT];
        let mut losses = Vec::with_capacity(RND_STEPS);
        for _ in 0..RND_STEPS {
            for b in 0..RND_BATCH {
                let i = rng.random_range(0..n);
                xb[b * d..(b + 1) * d].copy_from_slice(&x[i * d..(i + 1) * d]);
                yb[b * RND_OUTPUT..(b + 1) * RND_OUTPUT]
                    .copy_from_slice(&y[i * RND_OUTPUT..(i + 1) * RND_OUTPUT]);
            }
            let out = predictor
                .forward_cached(&xb, RND_BATCH, &mut cache)
                .map_err(|e| nn_error("predictor", &e))?;
            let scale = 2.0 / (RND_BATCH * RND_OUTPUT) as f32;
            let mut loss = 0.0f64;
            for ((g, o), t) in grad.iter_mut().zip(&out).zip(&yb) {
                let e = o - t;
                loss += f64::from(e * e);
                *g = scale * e;
            }
            losses.push(loss / (RND_BATCH * RND_OUTPUT) as f64);
            let mut grads = predictor.params().zeros_like();
            predictor
                .backward(&cache, &grad, &mut grads, None)
                .map_err(|e| nn_error("predictor", &e))?;
            opt.update(predictor.params_mut(), &grads, RND_LR);
        }
        let tail = &losses[losses.len().saturating_sub(50)..];
        let state = RndState {
            input_dim: d,
            target_seed,
            mean,
            std,
            predictor: predictor.params().flat(),
            samples: n,
            final_loss: tail.iter().sum::<f64>() / tail.len() as f64,
        };
        fitted.state =
            Some(
                serde_json::to_value(&state).map_err(|source| MonitorError::ConfigMismatch {
                    expected: "RndState",
                    source,
                })?,
            );
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ScoreConfig, Scorer};

    /// Episodes whose windows and chunks are `N(shift, 1)` draws (h = 4, A = 1, window 1: 5 features).
    fn episodes(n: usize, shift: f32, seed: u64) -> Vec<RolloutEpisode> {
        let mut rng = vigil_core::rng::seeded(seed);
        let mut draw = move || shift + rng.random_range(-1.0f32..1.0) * 1.7;
        (0..n)
            .map(|i| {
                let mut ep = crate::rollouts::synthetic_episode(i, true, 12);
                for v in ep.obs_windows.iter_mut().chain(ep.chunks.iter_mut()) {
                    *v = draw();
                }
                ep
            })
            .collect()
    }

    #[test]
    fn novel_inputs_score_higher_and_the_fit_is_deterministic() {
        let cal = episodes(20, 0.0, 1);
        let refs: Vec<&RolloutEpisode> = cal.iter().collect();
        let fit = || {
            let mut s = Scorer::new(ScoreConfig::of(ScoreKind::Rnd), None).unwrap();
            s.fit(&refs).unwrap();
            s
        };
        let scorer = fit();
        assert_eq!(
            scorer.fitted(),
            fit().fitted(),
            "same episodes, same weights"
        );
        let state = Rnd::state(scorer.fitted()).unwrap();
        assert_eq!((state.input_dim, state.samples), (5, 240));
        let mean_score = |eps: &[RolloutEpisode]| {
            let v: Vec<f64> = eps
                .iter()
                .flat_map(|e| scorer.step_scores(e).unwrap())
                .flatten()
                .collect();
            v.iter().sum::<f64>() / v.len() as f64
        };
        let (same, novel) = (
            mean_score(&episodes(5, 0.0, 2)),
            mean_score(&episodes(5, 4.0, 3)),
        );
        assert!(
            novel > 5.0 * same,
            "in distribution {same}, shifted {novel}"
        );
        // Calibration scores each episode with a fit on the others; the state is kept in the file.
        let cal_file = fit()
            .calibrate(&refs, 0.1, crate::QuantileRule::Conformal)
            .unwrap();
        assert!(cal_file.threshold > 0.0);
        let back: crate::FittedScore = serde_json::from_value(cal_file.config).unwrap();
        assert!(back.state.is_some());
    }

    #[test]
    fn scoring_without_a_fit_or_with_other_shapes_is_an_error() {
        let eps = episodes(2, 0.0, 4);
        let scorer = Scorer::new(ScoreConfig::of(ScoreKind::Rnd), None).unwrap();
        assert!(scorer.step_scores(&eps[0]).is_err());
        let mut fitted = Scorer::new(ScoreConfig::of(ScoreKind::Rnd), None).unwrap();
        fitted.fit(&[&eps[0], &eps[1]]).unwrap();
        let mut wide = eps[0].clone();
        wide.window_len = 2;
        wide.obs_windows = vec![0.0; 2 * wide.steps()];
        let e = fitted.step_scores(&wide).unwrap_err().to_string();
        assert!(e.contains("rnd calibration was fitted on 5"), "{e}");
    }
}
