//! The state-based curation baselines of the thesis (app. B), in the same framework as CUPID: they
//! score the same demonstrations from the same rollouts, but look at states, not at influence.
//!
//! - [`success_similarity`] (the thesis's own baseline): a demonstration's score is minus the sum, over
//!   the *successful* rollouts, of the mean L2 distance between the rollout's states and the
//!   demonstration's (`phi` = identity for low-dimensional states, as the thesis sets it).
//! - [`demo_score`] (Demo-SCORE, Chen et al. 2025): a small MLP classifier is trained to tell states of
//!   successful rollouts from states of failed ones; a demonstration's score is the mean predicted
//!   success probability of its states. It needs both outcomes among the rollouts, and says so when
//!   it cannot run (as under a shift where the base policy always fails).
//!
//! A sample's state is the current observation: the last frame of its observation window
//! ([`EpisodeStates::from_samples`]).

use rand::Rng as _;
use rand::seq::SliceRandom as _;
use serde::{Deserialize, Serialize};
use vigil_core::SampleLayout;
use vigil_nn::mlp::{Mlp, MlpCache, MlpConfig};
use vigil_nn::normalizer::StandardNormalizer;
use vigil_nn::optim::{AdamW, AdamWConfig};

use crate::error::{CurateError, Result};
use crate::features::{Samples, SetKind};

/// The states of one episode of a set.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeStates {
    /// Its set.
    pub set: SetKind,
    /// Its episode index in its dataset.
    pub episode_index: usize,
    /// Its recorded success (rollouts).
    pub success: Option<bool>,
    /// `[rows, state_dim]`, row-major.
    pub states: Vec<f32>,
}

impl EpisodeStates {
    /// One entry per episode of `samples` (cut with `layout`), each sample's state the last
    /// `obs_dim` values of its observation window.
    pub fn from_samples(samples: &Samples, layout: &SampleLayout) -> Vec<Self> {
        let (window_len, obs_dim) = (layout.window_len(), layout.obs_dim);
        samples
            .meta
            .episodes
            .iter()
            .map(|e| {
                let mut states = Vec::with_capacity(e.rows * obs_dim);
                for r in e.first_row..e.first_row + e.rows {
                    let w = &samples.windows[r * window_len..(r + 1) * window_len];
                    states.extend_from_slice(&w[window_len - obs_dim..]);
                }
                Self {
                    set: samples.meta.kind,
                    episode_index: e.episode_index,
                    success: e.success,
                    states,
                }
            })
            .collect()
    }
}

/// Success Similarity: per demonstration, `-sum over successful rollouts tau of mean over (s' in tau,
/// s in xi) of |s' - s|_2` (the thesis's formula, with each pair mean taken over the two episodes'
/// actual lengths instead of an assumed common `H`). Higher is more similar.
///
/// # Errors
/// [`CurateError::Argument`] when no rollout succeeded (nothing to be similar to) or a state is not
/// `state_dim` long.
pub fn success_similarity(
    demos: &[EpisodeStates],
    rollouts: &[EpisodeStates],
    state_dim: usize,
) -> Result<Vec<f64>> {
    check_dims(demos.iter().chain(rollouts), state_dim)?;
    let successes: Vec<&EpisodeStates> = rollouts
        .iter()
        .filter(|r| r.success == Some(true))
        .collect();
    if successes.is_empty() {
        return Err(CurateError::Argument {
            name: "method".into(),
            value: "success-similarity".into(),
            reason: format!(
                "needs at least one successful rollout; all {} failed",
                rollouts.len()
            ),
        });
    }
    let scores = demos
        .iter()
        .map(|xi| {
            let mut total = 0f64;
            for tau in &successes {
                let mut sum = 0f64;
                for s1 in tau.states.chunks_exact(state_dim) {
                    for s0 in xi.states.chunks_exact(state_dim) {
                        let d2: f32 = s1.iter().zip(s0).map(|(a, b)| (a - b) * (a - b)).sum();
                        sum += f64::from(d2.sqrt());
                    }
                }
                let pairs = (tau.states.len() / state_dim) * (xi.states.len() / state_dim);
                #[allow(clippy::cast_precision_loss)]
                if pairs > 0 {
                    total += sum / pairs as f64;
                }
            }
            -total
        })
        .collect();
    Ok(scores)
}

/// Demo-SCORE's classifier settings (defaults: the reference's hidden `[8, 8]`, AdamW lr 1e-4 and
/// weight decay 0.1, batch 1024).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DemoScoreConfig {
    /// Hidden widths of the classifier. Default `[8, 8]`.
    pub hidden: Vec<usize>,
    /// AdamW learning rate. Default 1e-4.
    pub lr: f64,
    /// AdamW weight decay. Default 0.1.
    pub weight_decay: f64,
    /// Minibatch size (states). Default 1024.
    pub batch: usize,
    /// Optimiser steps at most. Default 5000.
    pub steps: usize,
    /// Steps between validation checks (the best checkpoint is kept). Default 100.
    pub check_every: usize,
    /// Fraction of the successful and of the failed rollouts held out for validation (the
    /// reference validates on another checkpoint's rollouts; one checkpoint's rollouts are split
    /// here). Default 0.2.
    pub validation_fraction: f64,
    /// Seed of the split, the initial weights and the minibatches. Default 0.
    pub seed: u64,
}

impl Default for DemoScoreConfig {
    fn default() -> Self {
        Self {
            hidden: vec![8, 8],
            lr: 1e-4,
            weight_decay: 0.1,
            batch: 1024,
            steps: 5000,
            check_every: 100,
            validation_fraction: 0.2,
            seed: 0,
        }
    }
}

/// What training Demo-SCORE's classifier did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoScoreReport {
    /// Rollouts (successful, failed) in the training split.
    pub train_rollouts: (usize, usize),
    /// Rollouts (successful, failed) in the validation split.
    pub validation_rollouts: (usize, usize),
    /// The step of the kept checkpoint.
    pub best_step: usize,
    /// Its validation binary cross-entropy (class-balanced).
    pub validation_loss: f64,
    /// Its validation accuracy (class-balanced, threshold 0.5).
    pub validation_accuracy: f64,
}

/// Demo-SCORE: trains a classifier of rollout states (label = the episode's success; the loss
/// weights both classes equally), keeps the checkpoint with the lowest validation loss, and scores
/// each demonstration by its states' mean predicted success probability. The reference's dropout
/// (0.3) is not applied: vigil's MLP has none; the weight decay and the held-out checkpoint choice
/// are the regularisation here.
///
/// # Errors
/// [`CurateError::Argument`] when the rollouts lack successes or failures (at least 2 of each, so
/// both splits have both), or for a bad setting; network errors as [`CurateError::Argument`].
pub fn demo_score(
    demos: &[EpisodeStates],
    rollouts: &[EpisodeStates],
    state_dim: usize,
    config: &DemoScoreConfig,
) -> Result<(Vec<f64>, DemoScoreReport)> {
    check_dims(demos.iter().chain(rollouts), state_dim)?;
    let bad = |field: &str, value: String, reason: &str| CurateError::Argument {
        name: format!("demo-score {field}"),
        value,
        reason: reason.into(),
    };
    if config.batch == 0 || config.steps == 0 || config.check_every == 0 {
        return Err(bad(
            "batch / steps / check_every",
            format!(
                "{} / {} / {}",
                config.batch, config.steps, config.check_every
            ),
            "must be at least 1",
        ));
    }
    if !(config.validation_fraction > 0.0 && config.validation_fraction < 1.0) {
        return Err(bad(
            "validation_fraction",
            config.validation_fraction.to_string(),
            "must lie in (0, 1)",
        ));
    }
    let mut rng = vigil_core::rng::seeded(vigil_core::rng::derive_seed(config.seed, 0x44_53));
    let (mut wins, mut losses): (Vec<&EpisodeStates>, Vec<&EpisodeStates>) =
        rollouts.iter().partition(|r| r.success == Some(true));
    if wins.len() < 2 || losses.len() < 2 {
        return Err(CurateError::Argument {
            name: "method".into(),
            value: "demo-score".into(),
            reason: format!(
                "needs both successful and failed rollouts (at least 2 of each); these have {} successes and {} failures",
                wins.len(),
                losses.len()
            ),
        });
    }
    wins.shuffle(&mut rng);
    losses.shuffle(&mut rng);
    let held = |n: usize| -> usize {
        #[allow(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            clippy::cast_precision_loss
        )]
        let k = (n as f64 * config.validation_fraction).round() as usize;
        k.clamp(1, n - 1)
    };
    let (vw, vl) = (held(wins.len()), held(losses.len()));
    let gather = |eps: &[&EpisodeStates], label: f32| -> (Vec<f32>, Vec<f32>) {
        let x: Vec<f32> = eps.iter().flat_map(|e| e.states.iter().copied()).collect();
        let y = vec![label; x.len() / state_dim];
        (x, y)
    };
    let join = |a: (Vec<f32>, Vec<f32>), b: (Vec<f32>, Vec<f32>)| {
        let (mut x, mut y) = a;
        x.extend(b.0);
        y.extend(b.1);
        (x, y)
    };
    let (mut x_tr, y_tr) = join(gather(&wins[vw..], 1.0), gather(&losses[vl..], 0.0));
    let (mut x_va, y_va) = join(gather(&wins[..vw], 1.0), gather(&losses[..vl], 0.0));
    // Standardised by the training states.
    let norm = StandardNormalizer::fit(&x_tr, state_dim);
    norm.normalize(&mut x_tr);
    norm.normalize(&mut x_va);
    let n_tr = y_tr.len();
    #[allow(clippy::cast_precision_loss)]
    let pos = y_tr.iter().filter(|y| **y > 0.5).count() as f32;
    #[allow(clippy::cast_precision_loss)]
    let class_weight = |y: f32, n: usize, pos: f32| -> f32 {
        // Each class carries half the loss.
        if y > 0.5 {
            n as f32 / (2.0 * pos)
        } else {
            n as f32 / (2.0 * (n as f32 - pos))
        }
    };
    let nn = |e: &vigil_nn::NnError| bad("classifier", String::new(), &e.to_string());
    let mlp_config = MlpConfig {
        input_dim: state_dim,
        hidden: config.hidden.clone(),
        output_dim: 1,
        heads: 1,
    };
    let mut net = Mlp::new(
        mlp_config,
        vigil_core::rng::derive_seed(config.seed, 0x44_54),
    )
    .map_err(|e| nn(&e))?;
    let mut opt = AdamW::new(
        AdamWConfig {
            lr: config.lr,
            weight_decay: config.weight_decay,
            ..AdamWConfig::default()
        },
        net.params(),
    );
    let batch = config.batch.min(n_tr);
    let mut cache = MlpCache::new();
    let (mut xb, mut yb) = (vec![0f32; batch * state_dim], vec![0f32; batch]);
    let mut grad = vec![0f32; batch];
    let va_pos = y_va.iter().filter(|y| **y > 0.5).count();
    let validate = |net: &Mlp| -> Result<(f64, f64)> {
        let z = net.forward(&x_va, y_va.len()).map_err(|e| nn(&e))?;
        #[allow(clippy::cast_precision_loss)]
        let (n, p) = (y_va.len(), va_pos as f32);
        let (mut loss, mut correct) = (0f64, 0f64);
        for (z, y) in z.iter().zip(&y_va) {
            let w = f64::from(class_weight(*y, n, p));
            loss += w * f64::from(bce(*z, *y));
            if (*z > 0.0) == (*y > 0.5) {
                correct += w;
            }
        }
        #[allow(clippy::cast_precision_loss)]
        Ok((loss / n as f64, correct / n as f64))
    };
    let (mut best_loss, mut best_acc) = validate(&net)?;
    let (mut best_step, mut best) = (0, net.params().flat());
    for step in 1..=config.steps {
        for b in 0..batch {
            let i = rng.random_range(0..n_tr);
            xb[b * state_dim..(b + 1) * state_dim]
                .copy_from_slice(&x_tr[i * state_dim..(i + 1) * state_dim]);
            yb[b] = y_tr[i];
        }
        let z = net
            .forward_cached(&xb, batch, &mut cache)
            .map_err(|e| nn(&e))?;
        #[allow(clippy::cast_precision_loss)]
        let scale = 1.0 / batch as f32;
        for ((g, z), y) in grad.iter_mut().zip(&z).zip(&yb) {
            *g = scale * class_weight(*y, n_tr, pos) * (sigmoid(*z) - y);
        }
        let mut grads = net.params().zeros_like();
        net.backward(&cache, &grad, &mut grads, None)
            .map_err(|e| nn(&e))?;
        opt.update(net.params_mut(), &grads, config.lr);
        if step % config.check_every == 0 || step == config.steps {
            let (loss, acc) = validate(&net)?;
            if loss < best_loss {
                (best_loss, best_acc, best_step, best) = (loss, acc, step, net.params().flat());
            }
        }
    }
    net.params_mut().set_flat(&best).map_err(|e| nn(&e))?;
    let mut scores = Vec::with_capacity(demos.len());
    for d in demos {
        let rows = d.states.len() / state_dim;
        let mut x = d.states.clone();
        norm.normalize(&mut x);
        let z = net.forward(&x, rows).map_err(|e| nn(&e))?;
        #[allow(clippy::cast_precision_loss)]
        let mean_p = z.iter().map(|z| f64::from(sigmoid(*z))).sum::<f64>() / rows.max(1) as f64;
        scores.push(mean_p);
    }
    let report = DemoScoreReport {
        train_rollouts: (wins.len() - vw, losses.len() - vl),
        validation_rollouts: (vw, vl),
        best_step,
        validation_loss: best_loss,
        validation_accuracy: best_acc,
    };
    Ok((scores, report))
}

fn check_dims<'a>(
    sets: impl IntoIterator<Item = &'a EpisodeStates>,
    state_dim: usize,
) -> Result<()> {
    for e in sets {
        if state_dim == 0 || e.states.len() % state_dim != 0 {
            return Err(CurateError::Argument {
                name: format!("{} episode {} states", e.set.name(), e.episode_index),
                value: e.states.len().to_string(),
                reason: format!("not a whole number of states of {state_dim} values"),
            });
        }
    }
    Ok(())
}

fn sigmoid(z: f32) -> f32 {
    1.0 / (1.0 + (-z).exp())
}

/// Binary cross-entropy of logit `z` against label `y`, in the stable form.
fn bce(z: f32, y: f32) -> f32 {
    z.max(0.0) - z * y + (-z.abs()).exp().ln_1p()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(
        set: SetKind,
        i: usize,
        success: Option<bool>,
        states: &[[f32; 2]],
    ) -> EpisodeStates {
        EpisodeStates {
            set,
            episode_index: i,
            success,
            states: states.iter().flatten().copied().collect(),
        }
    }

    #[test]
    fn success_similarity_is_minus_the_mean_distance_to_the_successes() {
        let rollouts = [
            episode(SetKind::Rollouts, 0, Some(true), &[[0.0, 0.0], [0.0, 2.0]]),
            episode(SetKind::Rollouts, 1, Some(false), &[[100.0, 100.0]]),
        ];
        let demos = [
            episode(SetKind::Train, 0, None, &[[0.0, 1.0]]),
            episode(SetKind::Train, 1, None, &[[3.0, 0.0]]),
        ];
        let s = success_similarity(&demos, &rollouts, 2).unwrap();
        // Demo 0: distances 1 and 1 -> -1. Demo 1: 3 and sqrt(13) -> -(3 + sqrt 13) / 2.
        assert!((s[0] + 1.0).abs() < 1e-6, "{s:?}");
        assert!(
            (s[1] + f64::midpoint(3.0, 13f64.sqrt())).abs() < 1e-5,
            "{s:?}"
        );
        let all_failed = [episode(SetKind::Rollouts, 0, Some(false), &[[0.0, 0.0]])];
        let err = success_similarity(&demos, &all_failed, 2).unwrap_err();
        assert!(err.to_string().contains("all 1 failed"), "{err}");
    }

    #[test]
    fn demo_score_ranks_demonstrations_near_the_successful_states_first() {
        // Successful rollouts live at x > 0, failed ones at x < 0.
        let mut rng = vigil_core::rng::seeded(3);
        let mut rollouts = Vec::new();
        for i in 0..20 {
            let win = i % 2 == 0;
            let states: Vec<[f32; 2]> = (0..30)
                .map(|_| {
                    let x: f32 = rng.random_range(0.5..2.0);
                    [if win { x } else { -x }, rng.random_range(-1.0..1.0)]
                })
                .collect();
            rollouts.push(episode(SetKind::Rollouts, i, Some(win), &states));
        }
        let demos = [
            episode(SetKind::Train, 0, None, &[[1.5, 0.0], [1.0, 0.5]]),
            episode(SetKind::Train, 1, None, &[[-1.5, 0.0], [-1.0, 0.5]]),
            episode(SetKind::Holdout, 0, None, &[[0.8, -0.3]]),
        ];
        let config = DemoScoreConfig {
            lr: 1e-2,
            steps: 600,
            ..DemoScoreConfig::default()
        };
        let (s, report) = demo_score(&demos, &rollouts, 2, &config).unwrap();
        assert!(s[0] > 0.5 && s[2] > 0.5 && s[1] < 0.5, "{s:?}");
        assert!(report.validation_accuracy > 0.9, "{report:?}");
        assert_eq!(report.validation_rollouts, (2, 2));
        // Seeded: the same scores again.
        assert_eq!(demo_score(&demos, &rollouts, 2, &config).unwrap().0, s);
        // Only successes: it cannot run, and says why.
        let wins: Vec<_> = rollouts
            .iter()
            .filter(|r| r.success == Some(true))
            .cloned()
            .collect();
        let err = demo_score(&demos, &wins, 2, &config).unwrap_err();
        assert!(
            err.to_string().contains("10 successes and 0 failures"),
            "{err}"
        );
    }
}
